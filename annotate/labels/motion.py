"""Coarse motion direction in words, shared by every source.

HyT's thoughts say where the end effector is heading in the current moving subtask: at step t
the displacement d = p[end] - p[t] from the current end-effector position to the position where
the subtask ends (HiRobot-style, computed in the world / robot-base frame: +x forward, +y left,
+z up) is turned into ECoT-style words. Under `close_cm` the word is "close"; otherwise every
axis whose component passes `axis_cm` contributes its word, in the fixed order
forward/backward, left/right, up/down ("forward left down"). When |d| passes `close_cm` but no
single axis passes `axis_cm` (a diagonal of small components), the dominant axis speaks, so a
moving step is never left without a direction.

Everything is vectorised: a step's words are an index into a table of the 27 possible phrases,
so labelling runs at numpy speed (see benchmarks/bench_clevrskills.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CLOSE = "close"
# ECoT's word for a hand that stays put over a horizon (LIBERO's MOVE primitive); LIBERO's `move`
# column says it too, so a row's `move` and MOVE never disagree ("close" reads as "close gripper").
STILL = "stop"
_AXIS_WORDS = (("backward", "forward"), ("right", "left"), ("down", "up"))


@dataclass(frozen=True)
class MotionThresholds:
    """Thresholds in centimetres; `close_cm` is the paper's 1 cm."""

    close_cm: float = 1.0
    axis_cm: float = 1.0

    def __post_init__(self) -> None:
        if not (self.close_cm > 0 and self.axis_cm > 0):
            raise ValueError(f"motion thresholds must be positive, got {self}")


def _phrase_table() -> np.ndarray:
    """All phrases indexed by code = 9*sx + 3*sy + sz + 13, with s in {-1, 0, +1} per axis."""
    table = np.empty(27, dtype=object)
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            for sz in (-1, 0, 1):
                words = [
                    _AXIS_WORDS[axis][(sign + 1) // 2]
                    for axis, sign in enumerate((sx, sy, sz))
                    if sign != 0
                ]
                table[9 * sx + 3 * sy + sz + 13] = " ".join(words) if words else CLOSE
    return table


PHRASES = _phrase_table()
CLOSE_CODE = 13
_CODE_WEIGHTS = np.array([9.0, 3.0, 1.0])


def direction_codes(displacement: np.ndarray, thresholds: MotionThresholds = MotionThresholds()) -> np.ndarray:
    """Phrase codes (indices into PHRASES) for displacements of shape (N, 3) in metres."""
    d = np.asarray(displacement, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"displacement must have shape (N, 3), got {d.shape}")
    close = thresholds.close_cm / 100.0
    axis = thresholds.axis_cm / 100.0
    speaks = np.abs(d) >= axis
    far = np.einsum("ij,ij->i", d, d) >= close * close
    # A step far enough to move but with no axis over the threshold: the dominant axis speaks.
    silent = np.flatnonzero(far & ~speaks.any(axis=1))
    if silent.size:
        speaks[silent, np.abs(d[silent]).argmax(axis=1)] = True
    speaks &= far[:, None]
    return (np.copysign(speaks, d) @ _CODE_WEIGHTS + 13).astype(np.int8)


def direction_words(displacement: np.ndarray, thresholds: MotionThresholds = MotionThresholds()) -> np.ndarray:
    """Phrases ("forward left", "close", ...) for displacements of shape (N, 3) in metres."""
    return PHRASES[direction_codes(displacement, thresholds)]


def displacement_to_segment_end(
    positions: np.ndarray, starts: np.ndarray, stops: np.ndarray
) -> np.ndarray:
    """d[t] = positions[stop of t's segment] - positions[t] for every step t.

    `positions` holds T+1 end-effector positions (observation rows, the last one after the final
    action); segments are half-open step ranges [start, stop) that tile 0..T. The end of a
    segment is the observation after its last action, positions[stop].
    """
    positions = np.asarray(positions, dtype=np.float64)
    starts = np.asarray(starts, dtype=np.int64)
    stops = np.asarray(stops, dtype=np.int64)
    num_steps = positions.shape[0] - 1
    if starts.size == 0 or starts[0] != 0 or stops[-1] != num_steps or np.any(starts[1:] != stops[:-1]):
        raise ValueError("segments must tile the steps 0..T without gaps")
    end_of_step = np.repeat(stops, stops - starts)
    return positions[end_of_step] - positions[:num_steps]


def displacement_over_horizon(positions: np.ndarray, horizon: int) -> np.ndarray:
    """d[t] = positions[min(t + horizon, N - 1)] - positions[t] for each of N positions.

    The ECoT-style per-step motion primitive: where the end effector goes over the next
    `horizon` steps (clipped at the end of the episode, so the last steps read as stopping).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if horizon < 1:
        raise ValueError(f"the motion horizon must be at least 1 step, got {horizon}")
    ahead = np.minimum(np.arange(positions.shape[0]) + horizon, positions.shape[0] - 1)
    return positions[ahead] - positions
