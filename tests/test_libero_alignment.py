"""Which state a LIBERO demo's frames show: the layout is measured from obs/ee_pos, never assumed."""

from __future__ import annotations

import numpy as np
import pytest

from annotate.sources.libero.alignment import OBS_AFTER_ACTION, OBS_BEFORE_ACTION, detect

TOL = 0.01


def _path(t: int = 40, seed: int = 0) -> np.ndarray:
    """An end effector moving 1-2.5 cm per step, as LIBERO's OSC_POSE demos do."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(0.01, 0.025, (t, 3)) / np.sqrt(3), axis=0)


def test_frames_recorded_after_each_action_are_found():
    replayed = _path()  # EE of states[t], the state before action t
    stored = replayed[1:] + 5e-4  # obs after action t = states[t+1], plus a substep's lag
    stored = np.concatenate([stored, stored[-1:] + 0.01])  # the last frame: a state the file lacks
    a = detect(stored, replayed, TOL)
    assert a.kind == OBS_AFTER_ACTION
    assert a.gap_after < 1e-3 < TOL < a.gap_before


def test_frames_recorded_before_each_action_are_found():
    replayed = _path(seed=1)
    a = detect(replayed + 3e-4, replayed, TOL)
    assert a.kind == OBS_BEFORE_ACTION and a.gap_before < 1e-3 < TOL < a.gap_after


def test_demos_fitting_neither_layout_report_both_distances():
    replayed = _path(seed=2)
    stored = replayed[::-1].copy()  # another demo's motion
    a = detect(stored, replayed, TOL)
    assert a.kind is None and a.gap_before > TOL and a.gap_after > TOL
    text = a.describe()
    assert f"{a.gap_before * 100:.1f} cm from the states before" in text
    assert f"{a.gap_after * 100:.1f} cm from the states after" in text


def test_a_single_frame_off_by_a_step_decides_against_a_layout():
    replayed = _path(seed=3)
    stored = replayed.copy()
    stored[20] = replayed[21]  # one frame from the next instant: not the before layout
    a = detect(stored, replayed, TOL)
    assert a.kind is None and a.gap_before > TOL


def test_a_still_arm_is_not_ambiguous_in_effect():
    still = np.zeros((10, 3))
    assert detect(still, still, TOL).kind == OBS_BEFORE_ACTION  # frames are the same either way


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="must be"):
        detect(np.zeros((5, 3)), np.zeros((4, 3)), TOL)
    with pytest.raises(ValueError, match="must be"):
        detect(np.zeros((1, 3)), np.zeros((1, 3)), TOL)
