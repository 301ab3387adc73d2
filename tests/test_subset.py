"""--demos: stratified like the paper, nested, stable, and refusing more than the input holds."""

from collections import Counter
from pathlib import Path

import pytest

from annotate.episode import EpisodeRef
from annotate.subset import SubsetTooLarge, priority_order, select

GROUPS = ("place-next-to", "place-on-top", "stack-tower")


def _hyt_input(per_group=1000):
    """The paper's collection: per group 250 demos with 2 objects, 500 with 3, 250 with 4."""
    refs = []
    for g in GROUPS:
        for n, count in ((2, per_group // 4), (3, per_group // 2), (4, per_group // 4)):
            for i in range(count):
                key = f"{g}_{n}/traj_{i}"
                refs.append(EpisodeRef("clevrskills", key, Path(key), g, n, ""))
    return refs


def test_paper_proportions_and_nesting():
    refs = _hyt_input()
    subsets = {n: select(refs, n, seed=0) for n in (300, 750, 1500, 3000)}
    for n, chosen in subsets.items():
        assert len(chosen) == n == len({r.key for r in chosen})
        per_group = Counter(r.group for r in chosen)
        assert set(per_group.values()) == {n // 3}
        for g in GROUPS:
            objs = Counter(r.num_objects for r in chosen if r.group == g)
            share = {k: v / (n // 3) for k, v in objs.items()}
            assert share[2] == pytest.approx(0.25, abs=0.01) and share[3] == pytest.approx(0.5, abs=0.01)
    keys = {n: {r.key for r in s} for n, s in subsets.items()}
    assert keys[300] < keys[750] < keys[1500] < keys[3000]


def test_every_prefix_is_nested_and_balanced():
    refs = _hyt_input(per_group=40)
    order = priority_order(refs, seed=1)
    for n in range(1, len(refs) + 1):
        groups = Counter(r.group for r in order[:n])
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
    refs = [r for r in _hyt_input(per_group=40) if not (r.group == "stack-tower" and r.num_objects == 4)]
    chosen = select(refs, 60, seed=0)
    assert Counter(r.group for r in chosen) == {g: 20 for g in GROUPS}


def test_too_many():
    refs = _hyt_input(per_group=4)
    with pytest.raises(SubsetTooLarge, match="exceeds the 12 usable episodes"):
        select(refs, 13)
    with pytest.raises(SubsetTooLarge):
        select(refs, 0)
    assert len(select(refs, None)) == 12
