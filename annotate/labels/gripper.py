"""Gripper events, the one detector every source uses: when the gripper closes and when it opens.

The reading is mapped to a closure (0 = fully open .. 1 = fully closed, `closure`), whatever
the gripper's units: a teleop gripper's raw value, LIBERO's Panda finger opening in metres.
Whether the gripper is closed comes from a hysteresis (closed once the closure passes
`close_at`, open again only below `open_at`), so noise inside the band never makes an event and
no velocity threshold decides what an event is. Each closed stretch is a `GripperSpan`; its grasp
and release are placed where the reading crosses halfway between the level before and the level
after the change. That midpoint does not depend on the thresholds or on the object's width (a
gripper holding a thick object stops closing early), which a fixed threshold crossing would.

Teleop's keyframes use the grasp and release steps as they are. LIBERO's words and plans need
more than one step per event: a step's MOVE text says "close gripper" on every step the fingers
are seen closing, and the grounded planner anchors a pick at the first of those steps (where the
hand stopped to grasp), a carry at the last (the fingers have settled on the object) and a
place at the first opening step. So `finger_motions` widens each detected event to the run of
steps around its midpoint over which the fingers move faster than a speed: the speed only says
how far an event reaches, never whether there is one. Finger creep while squeezing an object,
jitter and small slips while holding are not events (they never cross the band), so they never
get words; the runs around real events are the ones LIBERO's velocity-run detector found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GripperThresholds:
    """Hysteresis thresholds on the closure (0 = fully open .. 1 = fully closed).

    `max_attempts` is teleop's keyframe rule (how many failed grasps a demo may hold); the
    detector itself does not use it."""

    close_at: float = 0.25
    open_at: float = 0.10
    max_attempts: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.open_at < self.close_at <= 1.0:
            raise ValueError(f"need 0 <= open_at < close_at <= 1, got open_at={self.open_at}, close_at={self.close_at}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")


@dataclass(frozen=True)
class GripperSpan:
    """One stretch the hysteresis reads as closed: samples [start, stop).

    `start` is the first closed sample (0: closed from the first sample, nothing grasped in view)
    and `stop` the first open one after it (the signal's length: still closed at the end).
    `grasp` / `release` are the midpoint steps of the closing and the opening; None where the
    span has no closing (closed from the first sample) or no opening (closed to the end).
    A release is always after its grasp."""

    start: int
    stop: int
    grasp: int | None
    release: int | None


@dataclass(frozen=True)
class GripperMotion:
    """The fingers closing or opening over steps [start, stop): step t is in it when the move from
    sample t to t+1 is part of the closing (opening)."""

    start: int
    stop: int
    kind: str  # close | open


def closure(gripper: np.ndarray, open_value: float, closed_value: float) -> np.ndarray:
    """The gripper reading mapped to 0 = open .. 1 = closed, whatever the gripper's units."""
    if open_value == closed_value:
        raise ValueError("--gripper-open-value and --gripper-closed-value must differ")
    return (np.asarray(gripper, dtype=np.float64) - open_value) / (closed_value - open_value)


def _checked(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    if c.ndim != 1 or c.size == 0:
        raise ValueError(f"the gripper closure must be one value per step, got shape {c.shape}")
    bad = np.flatnonzero(~np.isfinite(c))
    if bad.size:
        raise ValueError(f"the gripper closure is not finite at {bad.size} step(s), first at step {int(bad[0])} "
                         f"({c[bad[0]]}); drop or repair those readings before annotating")
    return c


def hysteresis(c: np.ndarray, thresholds: GripperThresholds) -> np.ndarray:
    """Closed/open state per sample; the state starts as the first sample says (closed at or
    above close_at) and flips only when the other threshold is crossed."""
    c = _checked(c)
    state = np.empty(len(c), dtype=bool)
    closed = bool(c[0] >= thresholds.close_at)
    for i, v in enumerate(c.tolist()):  # Python floats: the same comparisons, 10x faster than numpy scalars
        if closed and v <= thresholds.open_at:
            closed = False
        elif not closed and v >= thresholds.close_at:
            closed = True
        state[i] = closed
    return state


def _midpoint_event(c: np.ndarray, flip: int, lo: int, hi: int, closing: bool) -> int:
    """The step where the reading crosses halfway between the levels before and after `flip`.

    [lo, flip) is the run before the state change and [flip, hi) the run after it.
    """
    before = float(np.median(c[lo:flip]))
    after = float(np.median(c[flip:hi]))
    mid = 0.5 * (before + after)
    past = (c >= mid) if closing else (c <= mid)
    if past[flip]:
        # Walk back to the first sample of the stretch past the midpoint that contains `flip`.
        not_past = np.flatnonzero(~past[lo:flip])
        return lo + int(not_past[-1]) + 1 if not_past.size else lo
    ahead = np.flatnonzero(past[flip:hi])
    return flip + int(ahead[0]) if ahead.size else flip


def gripper_events(c: np.ndarray, thresholds: GripperThresholds) -> list[GripperSpan]:
    """The closed spans of a per-step closure signal, in order, with their grasp and release
    steps (see the module doc). ValueError when the signal is empty or not finite."""
    c = _checked(c)
    closed = hysteresis(c, thresholds)
    flips = np.flatnonzero(np.diff(closed.astype(np.int8))) + 1
    bounds = [0, *map(int, flips), len(c)]
    spans: list[GripperSpan] = []
    # Runs of constant state: run r spans [bounds[r], bounds[r+1]).
    for r in range(len(bounds) - 1):
        lo, hi = bounds[r], bounds[r + 1]
        if not closed[lo]:
            continue
        grasp = None if r == 0 else _midpoint_event(c, lo, bounds[r - 1], hi, closing=True)
        release = None if hi == len(c) else _midpoint_event(c, hi, lo, bounds[r + 2], closing=False)
        if grasp is not None and release is not None:
            release = max(release, grasp + 1)
        spans.append(GripperSpan(lo, hi, grasp, release))
    return spans


def closed_state(spans: list[GripperSpan], num_samples: int) -> np.ndarray:
    """The hysteresis state per sample, from the spans gripper_events found."""
    state = np.zeros(num_samples, dtype=bool)
    for sp in spans:
        state[sp.start:sp.stop] = True
    return state


def _runs(moving: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [s, e) of True, merged across one-step pauses."""
    runs: list[list[int]] = []
    t = 0
    while t < len(moving):
        if moving[t]:
            s = t
            while t < len(moving) and moving[t]:
                t += 1
            if runs and s - runs[-1][1] <= 1:
                runs[-1][1] = t
            else:
                runs.append([s, t])
        else:
            t += 1
    return [(s, e) for s, e in runs]


def finger_motions(c: np.ndarray, spans: list[GripperSpan], speed: float) -> list[GripperMotion]:
    """The steps over which the fingers move at each grasp and release of `spans`, in step order.

    An event's motion is the run of steps that moves the closure by more than `speed` per step
    in the event's direction (merged across one-step pauses) and carries the reading across the
    event's midpoint; a crossing slower than `speed` is the one step that crosses it. Only the
    events decide that there is a motion (see the module doc)."""
    c = _checked(c)
    v = np.diff(c)
    out: set[GripperMotion] = set()
    for kind, sign in (("close", 1.0), ("open", -1.0)):
        runs = _runs(sign * v > speed)
        for sp in spans:
            at = sp.grasp if kind == "close" else sp.release
            if at is None:
                continue
            step = max(at - 1, 0)  # the move from sample at-1 to at crosses the midpoint
            run = next(((s, e) for s, e in runs if s <= step < e), (step, step + 1))
            out.add(GripperMotion(run[0], run[1], kind))
    return sorted(out, key=lambda m: (m.start, m.kind))
