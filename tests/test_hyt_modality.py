"""Modality sampling: the paper's probabilities, a pure function of (seed, epoch, index)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotate.hyt.modality import ACT, FOLLOW, MODALITIES, THINK, ModalitySampler, uniform_draws

N = 200_000


def frequencies(codes: np.ndarray) -> dict[str, float]:
    return {m: float(np.mean(codes == i)) for i, m in enumerate(MODALITIES)}


def test_default_weights_are_the_papers_and_frequencies_match() -> None:
    sampler = ModalitySampler()
    assert sampler.probabilities == (0.25, 0.5, 0.25)
    freq = frequencies(sampler.draw(np.arange(N)))
    # sigma of a frequency at p = 0.5 over 200k draws is 0.0011; 0.005 is > 4 sigma.
    assert freq == pytest.approx({"act": 0.25, "think": 0.5, "follow": 0.25}, abs=0.005)


@pytest.mark.parametrize("weights", [{"act": 0.6, "think": 0.4}, {"act": 0.1, "think": 0.1, "follow": 0.8},
                                     {"follow": 1.0}])
def test_custom_weights_and_zero_weights_never_drawn(weights: dict[str, float]) -> None:
    codes = ModalitySampler(weights, seed=3).draw(np.arange(N), epoch=2)
    freq = frequencies(codes)
    for m in MODALITIES:
        p = weights.get(m, 0.0)
        if p == 0.0:
            assert freq[m] == 0.0
        else:
            assert freq[m] == pytest.approx(p, abs=0.005)


def test_same_sample_same_modality_regardless_of_batching_or_order() -> None:
    sampler = ModalitySampler(seed=7)
    idx = np.arange(5000)
    whole = sampler.draw(idx, epoch=1)
    perm = np.random.default_rng(0).permutation(idx)
    shuffled = sampler.draw(perm, epoch=1)
    assert np.array_equal(whole[perm], shuffled)
    singles = [sampler.modality(int(i), epoch=1) for i in idx[:300]]
    assert singles == [MODALITIES[c] for c in whole[:300]]
    # A second sampler with the same seed (another worker process) agrees.
    assert np.array_equal(ModalitySampler(seed=7).draw(idx, epoch=1), whole)


def test_seed_and_epoch_change_the_draws() -> None:
    idx = np.arange(20_000)
    base = ModalitySampler(seed=0).draw(idx, epoch=0)
    other_seed = ModalitySampler(seed=1).draw(idx, epoch=0)
    other_epoch = ModalitySampler(seed=0).draw(idx, epoch=1)
    # Independent draws agree with probability 0.25^2 + 0.5^2 + 0.25^2 = 0.375.
    assert np.mean(base == other_seed) == pytest.approx(0.375, abs=0.02)
    assert np.mean(base == other_epoch) == pytest.approx(0.375, abs=0.02)


def test_frames_without_thought_are_act_only() -> None:
    idx = np.arange(N)
    has = (idx % 3) != 0
    codes = ModalitySampler().draw(idx, has)
    assert np.all(codes[~has] == ACT)
    expected = ModalitySampler().expected_frequencies(float(has.mean()))
    assert frequencies(codes) == pytest.approx(expected, abs=0.005)
    assert set(np.unique(codes[has])) == {ACT, THINK, FOLLOW}


@pytest.mark.parametrize(
    ("weights", "message"),
    [({"act": 0.25, "think": 0.5}, "sum to 0.75"), ({"act": 1.0, "plan": 0.0}, "unknown modality"),
     ({"act": 1.5, "think": -0.5}, ">= 0"), ({"act": float("nan"), "think": 1.0}, "finite")],
)
def test_bad_weights_are_explained(weights: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ModalitySampler(weights)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), epoch=st.integers(0, 10_000), index=st.integers(0, 2**40))
def test_uniform_draws_are_in_unit_interval_and_deterministic(seed: int, epoch: int, index: int) -> None:
    a = uniform_draws(seed, epoch, np.array([index, index + 1]))
    b = uniform_draws(seed, epoch, np.array([index, index + 1]))
    assert np.array_equal(a, b)
    assert np.all((a >= 0) & (a < 1))
    assert a[0] != a[1]
