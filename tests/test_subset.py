"""--demos: stratified like the paper, nested, stable, and refusing more than the input holds."""

from collections import Counter
from pathlib import Path

import pytest

from annotate.episode import EpisodeRef
from annotate.sources import get_source
from annotate.subset import Strata, SubsetTooLarge, composition
from annotate.subset import priority_order as _priority_order
from annotate.subset import select as _select

STRATA = get_source("clevrskills").strata


def select(refs, demos, seed=0):
    return _select(refs, demos, seed, STRATA)


def priority_order(refs, seed=0):
    return _priority_order(refs, seed, STRATA)

GROUPS = ("place-next-to", "place-on-top", "stack-tower")


def _hyt_input(per_group=1000):
    """The paper's collection: per group 250 demos with 2 objects, 500 with 3, 250 with 4."""
    refs = []
    for g in GROUPS:
        for n, count in ((2, per_group // 4), (3, per_group // 2), (4, per_group // 4)):
            for i in range(count):
                key = f"{g}_{n}/traj_{i}"
                refs.append(EpisodeRef("clevrskills", key, Path(key), "", (g, n)))
    return refs


def test_paper_proportions_and_nesting():
    refs = _hyt_input()
    subsets = {n: select(refs, n, seed=0) for n in (300, 750, 1500, 3000)}
    for n, chosen in subsets.items():
        assert len(chosen) == n == len({r.key for r in chosen})
        per_group = Counter(r.stratum[0] for r in chosen)
        assert set(per_group.values()) == {n // 3}
        for g in GROUPS:
            objs = Counter(r.stratum[1] for r in chosen if r.stratum[0] == g)
            share = {k: v / (n // 3) for k, v in objs.items()}
            assert share[2] == pytest.approx(0.25, abs=0.01) and share[3] == pytest.approx(0.5, abs=0.01)
    keys = {n: {r.key for r in s} for n, s in subsets.items()}
    assert keys[300] < keys[750] < keys[1500] < keys[3000]


def test_every_prefix_is_nested_and_balanced():
    refs = _hyt_input(per_group=40)
    order = priority_order(refs, seed=1)
    for n in range(1, len(refs) + 1):
        groups = Counter(r.stratum[0] for r in order[:n])
        assert max(groups.values()) - min(groups.get(g, 0) for g in GROUPS) <= 1


def test_stable_across_runs_order_of_listing_and_seeds():
    refs = _hyt_input(per_group=100)
    a = [r.key for r in select(refs, 60, seed=0)]
    b = [r.key for r in select(list(reversed(refs)), 60, seed=0)]
    assert a == b
    assert a != [r.key for r in select(refs, 60, seed=1)]
    # the first episodes are fixed by content hashes, not by the machine: a known value
    assert priority_order(refs, seed=0)[0].key == priority_order(refs[::-1], seed=0)[0].key


def test_uneven_inputs_renormalise_over_what_exists():
    refs = [r for r in _hyt_input(per_group=40) if not (r.stratum[0] == "stack-tower" and r.stratum[1] == 4)]
    chosen = select(refs, 60, seed=0)
    assert Counter(r.stratum[0] for r in chosen) == {g: 20 for g in GROUPS}


def test_too_many():
    refs = _hyt_input(per_group=4)
    with pytest.raises(SubsetTooLarge, match="exceeds the 12 usable episodes"):
        select(refs, 13)
    with pytest.raises(SubsetTooLarge):
        select(refs, 0)
    assert len(select(refs, None)) == 12


def test_strata_come_from_the_source():
    assert get_source("clevrskills").strata.levels == ("task_group", "num_objects")
    assert get_source("libero").strata.levels == ("task",)
    assert get_source("teleop").strata == Strata()


def test_unstratified_order_is_the_keyed_hash_alone():
    refs = _hyt_input(per_group=40)
    order = _priority_order(refs, 0, Strata())
    assert [r.key for r in order] == sorted((r.key for r in refs), key=lambda k: __import__("hashlib").sha256(f"0:{k}".encode()).hexdigest())
    # no strata: the groups are not balanced any more (40 of one group would be a coincidence)
    assert _select(refs, 30, 0) != select(refs, 30)


def test_one_level_takes_equal_turns_with_weights():
    refs = [EpisodeRef("libero", f"{t}/demo_{i}", Path(t), "", (t,)) for t in ("a", "b") for i in range(30)]
    strata = Strata(("task",), ({"a": 2.0},))
    for n in range(1, 31):
        counts = Counter(r.stratum[0] for r in _priority_order(refs, 0, strata)[:n])
        assert abs(counts["a"] - 2 * n / 3) <= 1


def test_composition_nests_by_the_levels():
    refs = _hyt_input(per_group=8)
    assert composition(refs, STRATA) == {g: {"2": 2, "3": 4, "4": 2} for g in GROUPS}
    assert composition(refs) == {"all": 24}
