"""The shared gripper event detector (labels/gripper.py): noise never makes events, clean signals
give their events at the right steps, and the edges (closed from the first or to the last step,
never closed, not finite) are handled or refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotate.labels.gripper import (
    GripperMotion,
    GripperSpan,
    GripperThresholds,
    closed_state,
    finger_motions,
    gripper_events,
    hysteresis,
)

TH = GripperThresholds(close_at=0.25, open_at=0.10)
BAND = TH.close_at - TH.open_at
CLEAN = [0.0] * 10 + [0.2, 0.4, 0.6, 0.8] + [1.0] * 20 + [0.8, 0.6, 0.4, 0.2] + [0.0] * 10


def test_clean_open_close_open_is_one_span_at_the_midpoints() -> None:
    c = np.array(CLEAN)
    # Closed from the first sample at or above close_at (0.4 at 11) to the first at or below
    # open_at (0.0 at 38); the grasp / release where the reading crosses 0.5, halfway between
    # the open (0) and closed (1) levels.
    assert gripper_events(c, TH) == [GripperSpan(start=11, stop=38, grasp=12, release=36)]
    assert finger_motions(c, gripper_events(c, TH), speed=0.1) == [GripperMotion(9, 14, "close"), GripperMotion(33, 38, "open")]


def test_grasp_midpoint_does_not_depend_on_the_thresholds_or_the_object_width() -> None:
    thick = np.array([0.0] * 10 + [0.1, 0.2, 0.3] + [0.4] * 20 + [0.3, 0.2, 0.1] + [0.0] * 10)  # stops at 0.4
    for th in (GripperThresholds(0.15, 0.05), GripperThresholds(0.3, 0.12)):
        [span] = gripper_events(thick, th)
        assert (span.grasp, span.release) == (11, 34)  # first >= 0.2, and the first <= 0.2 after it


def test_closed_from_the_first_step_has_no_grasp() -> None:
    c = np.array([1.0] * 8 + [0.6, 0.2] + [0.0] * 6)
    assert gripper_events(c, TH) == [GripperSpan(start=0, stop=10, grasp=None, release=9)]
    assert finger_motions(c, gripper_events(c, TH), speed=0.1) == [GripperMotion(7, 10, "open")]


def test_closed_to_the_end_has_no_release() -> None:
    c = np.array([0.0] * 6 + [0.3, 0.7] + [1.0] * 8)
    assert gripper_events(c, TH) == [GripperSpan(start=6, stop=16, grasp=7, release=None)]


def test_all_open_and_all_closed() -> None:
    assert gripper_events(np.full(12, 0.2), TH) == []  # below close_at throughout: never closed
    assert gripper_events(np.full(12, 0.2), GripperThresholds(close_at=0.2, open_at=0.1)) == [GripperSpan(0, 12, None, None)]
    assert gripper_events(np.array([0.0]), TH) == []
    assert gripper_events(np.array([1.0]), TH) == [GripperSpan(0, 1, None, None)]


@pytest.mark.parametrize("bad, words", [
    (np.array([0.0, 0.1, np.nan, 1.0]), "not finite at 1 step(s), first at step 2"),
    (np.array([0.0, np.inf]), "first at step 1"),
    (np.array([]), "one value per step"),
    (np.zeros((4, 2)), "one value per step"),
])
def test_not_finite_or_misshaped_signals_are_refused(bad: np.ndarray, words: str) -> None:
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        gripper_events(bad, TH)
    with pytest.raises(ValueError):
        hysteresis(bad, TH)


def test_thresholds_are_checked() -> None:
    with pytest.raises(ValueError, match="open_at < close_at"):
        GripperThresholds(close_at=0.1, open_at=0.1)


@st.composite
def noisy_demos(draw):
    """Holds of 60-100 samples at an open level (<= 0.04) or a closed one (>= 0.4, the object's width),
    joined by linear ramps of 1-25 samples (slow ones dwell near the thresholds), plus uniform noise
    of up to 0.4 times the hysteresis band: a single threshold would flicker on it."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    starts_closed = draw(st.booleans())
    holds = draw(st.integers(1, 6))
    amplitude = draw(st.floats(0.0, 0.99 * BAND / 2.5))
    levels, closed = [], []
    for k in range(holds):
        is_closed = (k % 2 == 0) == starts_closed
        levels.append(rng.uniform(0.4, 1.0) if is_closed else rng.uniform(0.0, 0.04))
        closed.append(is_closed)
    samples, ramps = [], []  # ramps: (first ramp sample, first sample of the next hold)
    for k, level in enumerate(levels):
        if k:
            r = int(rng.integers(1, 26))
            prev = levels[k - 1]
            first = len(samples)
            samples += [prev + (level - prev) * i / (r + 1) for i in range(1, r + 1)]
            ramps.append((first, len(samples)))
        samples += [level] * int(rng.integers(60, 101))
    c = np.array(samples) + rng.uniform(-amplitude, amplitude, len(samples))
    return c, closed, ramps


@settings(max_examples=300, deadline=None)
@given(noisy_demos())
def test_noise_inside_the_band_never_makes_events(demo) -> None:
    c, closed, ramps = demo
    spans = gripper_events(c, TH)
    assert len(spans) == sum(closed)  # one span per closed hold: no spurious events, none lost
    assert np.array_equal(closed_state(spans, len(c)), hysteresis(c, TH))
    i = 0
    for k, is_closed in enumerate(closed):
        if not is_closed:
            continue
        sp = spans[i]
        i += 1
        if k == 0:
            assert sp.start == 0 and sp.grasp is None
        else:
            # The closing ramp: the grasp lies on it or on the first closed sample (the holds
            # outnumber the ramp samples of their run, so the levels are the holds').
            lo, hi = ramps[k - 1]
            assert lo <= sp.grasp <= hi and lo <= sp.start <= hi
        if k == len(closed) - 1:
            assert sp.stop == len(c) and sp.release is None
        else:
            lo, hi = ramps[k]
            assert lo <= sp.release <= hi and lo <= sp.stop <= hi
        if sp.grasp is not None and sp.release is not None:
            assert sp.release > sp.grasp
    motions = finger_motions(c, spans, speed=0.05)
    assert len(motions) == sum(sp.grasp is not None for sp in spans) + sum(sp.release is not None for sp in spans)
    for m in motions:  # each motion covers the move across its event's midpoint
        events = [sp.grasp if m.kind == "close" else sp.release for sp in spans]
        assert any(e is not None and m.start <= max(e - 1, 0) < m.stop for e in events)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 200), st.floats(0.0, 1.0))
def test_a_signal_that_never_reaches_close_at_has_no_events(seed: int, n: int, scale: float) -> None:
    c = np.random.default_rng(seed).uniform(0.0, scale * TH.close_at * 0.999, n)
    assert gripper_events(c, TH) == []
    assert finger_motions(c, [], speed=0.0) == []
