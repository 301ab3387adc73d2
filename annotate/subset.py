"""`--demos N`: a deterministic, stratified, nested subset of the episodes.

HyT trains on fixed subsets of 300 / 750 / 1500 / 3000 demos, subsampled per task group (equal
shares) and, within a group, 25% with 2 objects, 50% with 3 and 25% with 4. Every N must give a
subset of every larger N, on any machine, on every rerun.

Instead of computing per-stratum quotas for each N (rounding quotas can shrink a stratum as N
grows and break nesting), the selector builds one priority order of all episodes and takes its
first N: the order interleaves strata so that every prefix keeps the target proportions as
closely as integers allow, and within a stratum ranks episodes by a keyed hash of their stable
key. Adding episodes to the input never reorders the ones already ranked within a stratum.
"""

from __future__ import annotations

import hashlib
import re
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from annotate.episode import EpisodeRef

# The paper's shares of 2 / 3 / 4 objects within a task group; other counts weigh like 2 and 4.
OBJECT_WEIGHTS = {2: 1.0, 3: 2.0, 4: 1.0}


class SubsetTooLarge(ValueError):
    pass


@dataclass(frozen=True, order=True)
class Stratum:
    group: str
    num_objects: int


def _rank(seed: int, key: str) -> str:
    return hashlib.sha256(f"{seed}:{key}".encode()).hexdigest()


def _interleave(weights: dict[Any, float], sizes: dict[Any, int]) -> list[Any]:
    """A sequence of keys in which every prefix holds each key as close to its weight share as
    integers allow (largest deficit first); a key stops appearing once `sizes` of it are used,
    and the others share its weight from then on."""
    taken = {k: 0 for k in weights}
    active = [k for k in sorted(weights) if sizes[k] > 0]
    out: list[Any] = []
    while active:
        total = sum(weights[k] for k in active)
        n = len(out) + 1
        best = max(active, key=lambda k: (weights[k] / total * n - taken[k], -active.index(k)))
        out.append(best)
        taken[best] += 1
        if taken[best] == sizes[best]:
            active.remove(best)
    return out


def priority_order(refs: Sequence[EpisodeRef], seed: int = 0) -> list[EpisodeRef]:
    """All episodes in the order `--demos` takes them: the first N are the N-subset.

    Two levels, as the paper subsamples: task groups take equal turns, and within a group the
    object counts take turns by their weights, so group totals differ by at most one and a
    group's split is within one episode of 25 / 50 / 25 for every N.
    """
    strata: dict[Stratum, list[EpisodeRef]] = defaultdict(list)
    for ref in refs:
        strata[Stratum(ref.group, ref.num_objects)].append(ref)
    for members in strata.values():
        members.sort(key=lambda r: _rank(seed, r.key))
    groups = sorted({s.group for s in strata})
    within: dict[str, list[Stratum]] = {}
    for g in groups:
        inside = {s: OBJECT_WEIGHTS.get(s.num_objects, 1.0) for s in strata if s.group == g}
        within[g] = _interleave(inside, {s: len(strata[s]) for s in inside})
    group_turns = _interleave({g: 1.0 for g in groups}, {g: len(within[g]) for g in groups})
    position = {g: 0 for g in groups}
    taken = {s: 0 for s in strata}
    order: list[EpisodeRef] = []
    for g in group_turns:
        stratum = within[g][position[g]]
        position[g] += 1
        order.append(strata[stratum][taken[stratum]])
        taken[stratum] += 1
    return order


def select(refs: Sequence[EpisodeRef], demos: int | None, seed: int = 0) -> list[EpisodeRef]:
    """The `--demos` subset (all episodes when demos is None), in key order for the output."""
    if demos is None:
        return sorted(refs, key=lambda r: natural_key(r.key))
    if demos <= 0:
        raise SubsetTooLarge(f"--demos must be positive, got {demos}")
    if demos > len(refs):
        raise SubsetTooLarge(f"--demos {demos} exceeds the {len(refs)} usable episodes in the input")
    chosen = priority_order(refs, seed)[:demos]
    return sorted(chosen, key=lambda r: natural_key(r.key))


def natural_key(key: str) -> tuple:
    """'traj_2' before 'traj_10'."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", key))


def composition(refs: Sequence[EpisodeRef]) -> dict[str, dict[str, int]]:
    """{group: {num_objects: count}} of a set of episodes, for summaries and the manifest."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in refs:
        out[r.group][str(r.num_objects)] += 1
    return {g: dict(sorted(c.items())) for g, c in sorted(out.items())}
