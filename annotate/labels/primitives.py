"""Per-step motion primitives of a LIBERO episode: where the hand goes, and what the fingers do.

The direction comes from the shared motion module on the end-effector displacement over the
next `horizon` steps (ECoT's primitive, e.g. "move forward down"); the gripper words from the
finger opening itself, not from the commanded action, so a command the fingers do not follow
(already closed, blocked by an object) says nothing. A step reads e.g. "move up, close gripper",
"open gripper" or, when nothing moves, "stop".

The grasps and releases are the shared detector's (labels/gripper.py: hysteresis on the closure,
as teleop's keyframes use it); "close gripper" / "open gripper" cover the steps the fingers move
at each of them, which is also what the grounded planner reads as a grasp cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.labels.gripper import GripperMotion, GripperThresholds, closure, finger_motions, gripper_events
from annotate.labels.motion import CLOSE, STILL, MotionThresholds, direction_words, displacement_over_horizon

PANDA_OPEN = 0.08  # metres between the Panda's fingers when fully open (two 0.04 m joints): closure 0
# Closed once the fingers are 8 mm in from fully open, open again within 4 mm of it: the 4 mm
# band is the change the velocity-run detector this replaces required of a closing or opening.
GRIPPER = GripperThresholds(close_at=0.10, open_at=0.05)
GRIPPER_SPEED = 5e-4 / PANDA_OPEN  # closure per step (0.5 mm of opening): below it the fingers are still


def finger_opening(gripper_qpos: np.ndarray) -> np.ndarray:
    """Opening between the Panda's fingers (left joint - right joint), metres."""
    q = np.asarray(gripper_qpos, dtype=np.float64)
    return q[:, 0] - q[:, 1]


def gripper_spans(opening: np.ndarray) -> list[GripperMotion]:
    """The steps over which the fingers close or open, from the finger opening in metres: the
    shared detector's events (labels.gripper), each widened to the steps the fingers move."""
    c = closure(opening, open_value=PANDA_OPEN, closed_value=0.0)
    return finger_motions(c, gripper_events(c, GRIPPER), GRIPPER_SPEED)


def gripper_words(num_steps: int, spans: list[GripperMotion]) -> np.ndarray:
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
    spans: list[GripperMotion]  # the steps the fingers close / open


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
