"""Which modality (act / think / follow) each training sample gets: the paper's Monte Carlo estimate.

HyT does not sum the three losses per frame; each sample draws one modality with probabilities
w_act, w_think, w_follow (paper: 0.25 / 0.5 / 0.25), so a batch mixes modalities without
repeating the same frame three times. The draw is a pure function of (seed, epoch, frame index):
a counter-based hash (splitmix64), not a stateful generator, so the same frame gets the same
modality whichever DataLoader worker or rank reads it, however many workers there are, and in
whatever order the shuffle delivers it. A new epoch redraws, so over ten epochs a frame is seen
in the modalities in proportion to the weights. Frames without a thought can only be act.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

MODALITIES: tuple[str, ...] = ("act", "think", "follow")
ACT, THINK, FOLLOW = 0, 1, 2
DEFAULT_WEIGHTS: dict[str, float] = {"act": 0.25, "think": 0.5, "follow": 0.25}
MODALITY_TOKENS: dict[str, str] = {"act": "<act>", "think": "<think>", "follow": "<follow>"}

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser: a bijective, well-mixed uint64 -> uint64 (arrays wrap mod 2^64)."""
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * _MUL1
    x = (x ^ (x >> np.uint64(27))) * _MUL2
    return x ^ (x >> np.uint64(31))


def uniform_draws(seed: int, epoch: int, index: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) numbers, one per sample index, determined by (seed, epoch, index) alone."""
    idx = np.asarray(index, dtype=np.int64).astype(np.uint64)
    key = _splitmix64(np.array([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
    key = _splitmix64(key ^ np.array([epoch & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
    bits = _splitmix64(key ^ _splitmix64(idx))
    return (bits >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def normalise_weights(weights: Mapping[str, float] | None) -> tuple[float, float, float]:
    """Validate modality weights and return (p_act, p_think, p_follow).

    Missing modalities get 0. The weights are probabilities, so they must sum to 1: a typo that
    drops one (e.g. only act and think given) is an error rather than a silent renormalisation.
    """
    if weights is None:
        weights = DEFAULT_WEIGHTS
    unknown = sorted(set(weights) - set(MODALITIES))
    if unknown:
        raise ValueError(f"unknown modality weight(s) {unknown}; the modalities are {list(MODALITIES)}")
    probs = tuple(float(weights.get(m, 0.0)) for m in MODALITIES)
    bad = [m for m, p in zip(MODALITIES, probs) if not math.isfinite(p) or p < 0]
    if bad:
        raise ValueError(f"modality weight(s) {bad} must be finite and >= 0, got {dict(weights)}")
    total = sum(probs)
    if abs(total - 1.0) > 1e-6:
        raise ValueError(
            f"modality weights {dict(weights)} sum to {total:g}; they are sampling probabilities and "
            "must sum to 1 (the paper uses act 0.25, think 0.5, follow 0.25)"
        )
    return probs  # type: ignore[return-value]


@dataclass(frozen=True)
class ModalitySampler:
    """Draws a modality per sample from (seed, epoch, sample index)."""

    weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    seed: int = 0
    probabilities: tuple[float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "probabilities", normalise_weights(self.weights))

    def draw(self, index: np.ndarray, has_thought: np.ndarray | None = None, epoch: int = 0) -> np.ndarray:
        """Modality codes (ACT / THINK / FOLLOW, int8) for an array of sample indices.

        Where `has_thought` is false the code is ACT whatever was drawn: think needs a thought to
        predict and follow one to condition on.
        """
        u = uniform_draws(self.seed, epoch, index)
        p_act, p_think, _ = self.probabilities
        codes = np.where(u < p_act, ACT, np.where(u < p_act + p_think, THINK, FOLLOW)).astype(np.int8)
        # Guard the edge a float sum can leave: a modality with weight 0 is never drawn.
        for code, p in enumerate(self.probabilities):
            if p == 0.0:
                codes[codes == code] = int(np.argmax(self.probabilities))
        if has_thought is not None:
            codes = np.where(np.asarray(has_thought, dtype=bool), codes, ACT).astype(np.int8)
        return codes

    def modality(self, index: int, has_thought: bool = True, epoch: int = 0) -> str:
        """The modality name of one sample."""
        return MODALITIES[int(self.draw(np.array([index]), np.array([has_thought]), epoch)[0])]

    def expected_frequencies(self, thought_fraction: float = 1.0) -> dict[str, float]:
        """The modality frequencies to expect when a fraction of the frames has a thought."""
        p_act, p_think, p_follow = self.probabilities
        return {
            "act": p_act * thought_fraction + (1.0 - thought_fraction),
            "think": p_think * thought_fraction,
            "follow": p_follow * thought_fraction,
        }
