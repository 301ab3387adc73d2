"""The paper's teleop subtasks from gripper events: grasp, release and three keyframes.

Grasp = the gripper closing, release = it opening. The gripper reading is noisy and ramps over
several steps, so the open/closed state comes from a hysteresis (closed once the closure passes
`close_at`, open again only below `open_at`), and the moment of each event is placed where the
reading crosses halfway between the level before and the level after it. That midpoint does not
depend on the thresholds or on the object's width (a gripper holding a thick object stops
closing early), which a fixed threshold crossing would.

A demonstration may hold failed attempts: the gripper closes on nothing, opens, and the operator
tries again. The grasp used is the one that leads to the release: of the closed intervals that
end by opening, the one that carries the gripper farthest (failed attempts open where they
closed), at most `max_attempts` into the episode, as the paper allows three.

Keyframes, on the output steps: (i) the first step within `keyframe_cm` of the grasp position,
(ii) the grasp, (iii) the first step after the grasp within `keyframe_cm` of the release
position. Subtasks: move to obj1 until (i), pick up until (ii), move {position} obj2 until
(iii), place until the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.episode import Segment
from annotate.sources.teleop.instruction import PlaceInstruction
from annotate.thoughts.templates import render

SUBTASK_TEMPLATE = "teleop/subtask.j2"


class KeyframeError(ValueError):
    """No usable grasp / release in the gripper signal; the message says which and where."""


@dataclass(frozen=True)
class GripperThresholds:
    """Hysteresis thresholds on the closure (0 = fully open .. 1 = fully closed)."""

    close_at: float = 0.25
    open_at: float = 0.10
    max_attempts: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.open_at < self.close_at <= 1.0:
            raise ValueError(f"need 0 <= open_at < close_at <= 1, got open_at={self.open_at}, close_at={self.close_at}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")


@dataclass(frozen=True)
class Keyframes:
    """Step indices into the output steps (observations 0..T)."""

    near_grasp: int  # (i)
    grasp: int  # (ii)
    near_release: int  # (iii)
    release: int
    attempts: int  # closed intervals up to and including the one used
    closed: np.ndarray  # (T+1,) hysteresis state per observation


def closure(gripper: np.ndarray, open_value: float, closed_value: float) -> np.ndarray:
    """The gripper reading mapped to 0 = open .. 1 = closed, whatever the gripper's units."""
    if open_value == closed_value:
        raise ValueError("--gripper-open-value and --gripper-closed-value must differ")
    return (np.asarray(gripper, dtype=np.float64) - open_value) / (closed_value - open_value)


def hysteresis(c: np.ndarray, thresholds: GripperThresholds) -> np.ndarray:
    """Closed/open state per sample; the state starts as the first sample says (closed at or
    above close_at) and flips only when the other threshold is crossed."""
    state = np.empty(len(c), dtype=bool)
    closed = bool(c[0] >= thresholds.close_at)
    for i, v in enumerate(c):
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


def find_keyframes(c: np.ndarray, positions: np.ndarray, keyframe_cm: float,
                   thresholds: GripperThresholds) -> Keyframes:
    """Grasp, release and keyframes (i)-(iii) from the closure and positions of the T+1
    observations; raise KeyframeError when there is no usable grasp-then-release."""
    c = np.asarray(c, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    closed = hysteresis(c, thresholds)
    flips = np.flatnonzero(np.diff(closed.astype(np.int8))) + 1
    bounds = np.concatenate([[0], flips, [len(c)]])
    # Runs of constant state: run r spans [bounds[r], bounds[r+1]).
    run_closed = [bool(closed[bounds[r]]) for r in range(len(bounds) - 1)]

    intervals: list[tuple[int, int | None]] = []  # (closing run index, opening run index | None)
    for r, is_closed in enumerate(run_closed):
        if is_closed and r > 0:
            intervals.append((r, r + 1 if r + 1 < len(run_closed) else None))
    released = [(k, r, o) for k, (r, o) in enumerate(intervals) if o is not None]
    if not released:
        if run_closed[0] and len(run_closed) > 1:
            raise KeyframeError(
                f"release before grasp: the gripper starts closed and opens at step {int(bounds[1])} before "
                "any grasp, and no grasp is released after it; if your gripper reads 0 when open, swap "
                "--gripper-open-value and --gripper-closed-value"
            )
        if intervals:
            step = int(bounds[intervals[0][0]])
            raise KeyframeError(f"no release: the gripper closes at step {step} and never opens again")
        if run_closed[0]:
            raise KeyframeError(
                f"no grasp: the gripper reads closed for the whole episode (closure at least {c.min():.2f}, never down "
                f"to --open-at {thresholds.open_at:g}); check --gripper-open-value / --gripper-closed-value"
            )
        raise KeyframeError(
            f"no grasp: the gripper never closes (closure peaks at {c.max():.2f}, below --close-at "
            f"{thresholds.close_at:g}; 0 = --gripper-open-value, 1 = --gripper-closed-value)"
        )

    events = []
    for k, r, o in released:
        grasp = _midpoint_event(c, int(bounds[r]), int(bounds[r - 1]), int(bounds[r + 1]), closing=True)
        release = _midpoint_event(c, int(bounds[o]), int(bounds[r]), int(bounds[o + 1]), closing=False)
        release = max(release, grasp + 1)
        events.append((float(np.linalg.norm(p[release] - p[grasp])), k, grasp, release))
    carry, k, grasp, release = max(events, key=lambda e: (e[0], e[1]))
    attempts = k + 1
    if attempts > thresholds.max_attempts:
        raise KeyframeError(
            f"the grasp that leads to the release is attempt {attempts}, more than --max-attempts "
            f"{thresholds.max_attempts} (closings at steps {[int(bounds[r]) for r, _ in intervals]})"
        )
    radius = keyframe_cm / 100.0
    near_grasp = int(np.flatnonzero(np.linalg.norm(p[: grasp + 1] - p[grasp], axis=1) <= radius)[0])
    after = np.linalg.norm(p[grasp:release + 1] - p[release], axis=1) <= radius
    near_release = grasp + int(np.flatnonzero(after)[0])
    return Keyframes(near_grasp, grasp, near_release, release, attempts, closed)


def subtask_segments(kf: Keyframes, num_steps: int, instruction: PlaceInstruction) -> list[Segment]:
    """The paper's four subtasks as segments tiling steps 0..T-1; empty ones are left out."""
    parts = {"obj1": instruction.obj1, "position": instruction.position, "obj2": instruction.obj2}
    plan = (
        (0, kf.near_grasp, "move", True, (instruction.obj1,), instruction.obj1),
        (kf.near_grasp, kf.grasp, "pick", False, (instruction.obj1,), instruction.obj1),
        (kf.grasp, kf.near_release, "carry", True, (instruction.obj1,), instruction.obj2),
        (kf.near_release, num_steps, "place", False, (instruction.obj1,), instruction.obj2),
    )
    segments = []
    for start, stop, kind, moving, objects, target in plan:
        start, stop = min(start, num_steps), min(stop, num_steps)
        if stop > start:
            text = render(SUBTASK_TEMPLATE, kind=kind, **parts)
            segments.append(Segment(start, stop, kind, text, moving, label="teleop-keyframes",
                                    objects=objects, target=target))
    return segments
