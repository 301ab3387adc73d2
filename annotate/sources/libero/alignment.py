"""Which simulator state each stored frame of a LIBERO demo was rendered at.

Two layouts exist and neither file says which it is. LIBERO's own `scripts/create_dataset.py`
(the original release) replays each teleoperated demo and stores, for step t, `states[t]` = the
state BEFORE action t but every `obs/*` entry (frames, ee_pos, gripper and joint states) as
`env.step(actions[t])` returned it, AFTER the action: frame t shows states[t+1], and the last
frame a state the file does not hold. OpenVLA's regenerated files record the observation before
stepping: frame t shows states[t]. Labels (boxes, gripper pixel) computed from the wrong state
are drawn one step off, so the layout is measured per demo: the stored obs/ee_pos against the
end effector of the replayed states at offset 0 and at offset +1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.formats.libero_hdf5 import ALIGNMENTS, OBS_AFTER_ACTION, OBS_BEFORE_ACTION  # noqa: F401  (defined with the file format)


@dataclass(frozen=True)
class Alignment:
    """The layout a demo fits, and how far its stored obs/ee_pos is from each candidate (m)."""

    kind: str | None  # None: it fits neither within the tolerance
    gap_before: float  # max |ee_pos[t] - EE(states[t])|
    gap_after: float  # max |ee_pos[t] - EE(states[t+1])| over t < T-1

    def describe(self) -> str:
        return (f"{self.gap_before * 100:.1f} cm from the states before each action (OpenVLA's layout), "
                f"{self.gap_after * 100:.1f} cm from the states after it (LIBERO's original layout)")


def detect(stored_ee: np.ndarray, replayed_ee: np.ndarray, tolerance_m: float) -> Alignment:
    """The layout whose replayed end effector is nearer to the stored one over the whole demo.

    `replayed_ee[t]` is the end effector of `states[t]`. The last frame of an obs-after-action
    demo has no stored state to compare with, so offset +1 is judged on the first T-1 frames
    (the caller steps the last action and checks that frame too). Both gaps are worst cases:
    one frame from the wrong instant is enough to reject a layout.
    """
    stored = np.asarray(stored_ee, dtype=np.float64)
    replayed = np.asarray(replayed_ee, dtype=np.float64)
    if stored.shape != replayed.shape or stored.ndim != 2 or stored.shape[0] < 2:
        raise ValueError(f"stored {stored.shape} and replayed {replayed.shape} end effectors must be (T >= 2, 3)")
    before = float(np.max(np.linalg.norm(stored - replayed, axis=1)))
    after = float(np.max(np.linalg.norm(stored[:-1] - replayed[1:], axis=1)))
    best = min(before, after)
    if best > tolerance_m:
        return Alignment(None, before, after)
    # Equal gaps (an arm that never moved) cannot tell; the frames are then the same either way.
    return Alignment(OBS_AFTER_ACTION if after < before else OBS_BEFORE_ACTION, before, after)
