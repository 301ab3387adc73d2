"""Actions [dx, dphi, gripper] from consecutive end-effector poses, and the no-motion filter.

The paper extracts [dx, dphi, gripper] from the end-effector and gripper positions and drops
"no-motion operations" (dx and dphi zero). Conventions, stated once:

* dx = p[k+1] - p[k] in metres, in the robot base frame of the recording.
* dphi = the wrapped difference of roll, pitch and yaw (extrinsic x-y-z Euler angles of the base
  frame, see rotations.py), radians in [-pi, pi): crossing yaw = +-pi is a small step, not 2 pi.
* gripper = the absolute gripper opening of the next observation (what the step brings the
  gripper to), in the recording's own units; not a difference.

A step is no-motion when |dx| and |dphi| are within `still_m` / `still_rad` on every axis and the
gripper does not move by more than `still_gripper` (in closure units, 0 open .. 1 closed). The
gripper clause is deliberate: a grasp is usually made with the arm at rest, and dropping those
steps would drop the grasp itself. After dropping, actions are recomputed between the steps that
remain, so the kept sequence stays exactly chained: p[next kept] = p[kept] + dx.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.rotations import wrap_angle

ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]


@dataclass(frozen=True)
class StillTolerance:
    still_m: float = 1e-5
    still_rad: float = 1e-4
    still_gripper: float = 0.05

    def __post_init__(self) -> None:
        if min(self.still_m, self.still_rad, self.still_gripper) < 0:
            raise ValueError(f"no-motion tolerances must be >= 0, got {self}")


@dataclass(frozen=True)
class Steps:
    """The steps that survive the filter, as indices into the resampled frames.

    `observations` has T+1 entries: rows 0..T-1 are the output steps, the last one is the final
    observation (the end point of the last action). `actions` is (T, 7).
    """

    observations: np.ndarray
    actions: np.ndarray
    filtered: int


def pose_deltas(pose: np.ndarray) -> np.ndarray:
    """(N, 6) poses [x, y, z, roll, pitch, yaw] -> (N-1, 6) [dx, dphi] with angles wrapped."""
    d = np.diff(np.asarray(pose, dtype=np.float64), axis=0)
    d[:, 3:] = wrap_angle(d[:, 3:])
    return d


def filter_no_motion(pose: np.ndarray, gripper: np.ndarray, closure: np.ndarray,
                     tolerance: StillTolerance = StillTolerance()) -> Steps:
    """Drop no-motion steps and build the actions of the ones that remain.

    `pose` (N, 6) and `gripper` (N,) are the resampled frames; `closure` (N,) is the gripper
    normalised to 0 open .. 1 closed, which the gripper clause of the test compares.
    """
    d = pose_deltas(pose)
    dc = np.abs(np.diff(np.asarray(closure, dtype=np.float64)))
    still = (
        (np.abs(d[:, :3]).max(axis=1) <= tolerance.still_m)
        & (np.abs(d[:, 3:]).max(axis=1) <= tolerance.still_rad)
        & (dc <= tolerance.still_gripper)
    )
    kept = np.flatnonzero(~still)
    observations = np.append(kept, len(pose) - 1)
    actions = np.empty((len(kept), 7), dtype=np.float64)
    actions[:, :6] = pose_deltas(pose[observations])
    actions[:, 6] = np.asarray(gripper, dtype=np.float64)[observations[1:]]
    return Steps(observations=observations, actions=actions, filtered=int(still.sum()))
