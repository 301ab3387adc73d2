"""Per-step motion primitives of a LIBERO episode: where the hand goes, and what the fingers do.

The direction comes from the shared motion module on the end-effector displacement over the
next `horizon` steps (ECoT's primitive, e.g. "move forward down"); the gripper words from the
finger opening itself, not from the commanded action, so a command the fingers do not follow
(already closed, blocked by an object) says nothing. A step reads e.g. "move up, close gripper",
"open gripper" or, when nothing moves, "stop".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.labels.motion import CLOSE, STILL, MotionThresholds, direction_words, displacement_over_horizon

GRIPPER_SPEED = 5e-4  # metres of finger opening per step: below it the fingers are still
GRIPPER_CHANGE = 0.004  # a closing or opening must change the opening by this much to count


@dataclass(frozen=True)
class GripperSpan:
    """The fingers closing or opening over steps [start, stop)."""

    start: int
    stop: int
    kind: str  # close | open


def finger_opening(gripper_qpos: np.ndarray) -> np.ndarray:
    """Opening between the Panda's fingers (left joint - right joint), metres."""
    q = np.asarray(gripper_qpos, dtype=np.float64)
    return q[:, 0] - q[:, 1]


def gripper_spans(opening: np.ndarray, speed: float = GRIPPER_SPEED, change: float = GRIPPER_CHANGE) -> list[GripperSpan]:
    """Maximal runs of steps over which the fingers close (or open), merged across one-step
    pauses, kept when they change the opening by at least `change`. A run that starts at step
    t began with the action taken at t; it stops at the first step the fingers are still."""
    w = np.asarray(opening, dtype=np.float64)
    v = np.diff(w)
    spans: list[GripperSpan] = []
    for kind, sign in (("close", -1.0), ("open", 1.0)):
        moving = sign * v > speed
        t = 0
        runs: list[list[int]] = []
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
        for s, e in runs:
            if sign * (w[e] - w[s]) >= change:
                spans.append(GripperSpan(s, e, kind))
    return sorted(spans, key=lambda sp: sp.start)


def gripper_words(num_steps: int, spans: list[GripperSpan]) -> np.ndarray:
    """'close gripper' / 'open gripper' / '' per step."""
    words = np.full(num_steps, "", dtype=object)
    for sp in spans:
        words[sp.start:sp.stop] = f"{sp.kind} gripper"
    return words


@dataclass(frozen=True)
class Primitives:
    displacement: np.ndarray  # (T, 3) metres over the horizon
    direction: np.ndarray  # (T,) motion-module phrases ("forward left", "close" = not moving)
    text: np.ndarray  # (T,) the MOVE text of each step
    spans: list[GripperSpan]


def motion_primitives(ee_pos: np.ndarray, opening: np.ndarray, horizon: int, thresholds: MotionThresholds) -> Primitives:
    d = displacement_over_horizon(ee_pos, horizon)
    direction = direction_words(d, thresholds)
    spans = gripper_spans(opening)
    grip = gripper_words(len(d), spans)
    text = np.empty(len(d), dtype=object)
    for i, (dirn, g) in enumerate(zip(direction, grip)):
        parts = ([] if dirn == CLOSE else [f"move {dirn}"]) + ([g] if g else [])
        text[i] = ", ".join(parts) if parts else STILL
    return Primitives(d, direction, text, spans)
