"""`--demos N`: a deterministic, stratified, nested subset of the episodes.

HyT trains on fixed subsets of 300 / 750 / 1500 / 3000 demos, subsampled per task group (equal
shares) and, within a group, 25% with 2 objects, 50% with 3 and 25% with 4. Every N must give a
subset of every larger N, on any machine, on every rerun.

Instead of computing per-stratum quotas for each N (rounding quotas can shrink a stratum as N
grows and break nesting), the selector builds one priority order of all episodes and takes its
first N: the order interleaves strata so that every prefix keeps the target proportions as
closely as integers allow, and within a stratum ranks episodes by a keyed hash of their stable
key. Adding episodes to the input never reorders the ones already ranked within a stratum.

The strata are the source's (`Source.strata`, values in `EpisodeRef.stratum`): ClevrSkills has
task group x object count with the paper's 1:2:1, LIBERO its tasks, teleop none; nothing here
knows a source.
"""

from __future__ import annotations

import hashlib
import re
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from annotate.episode import EpisodeRef


class SubsetTooLarge(ValueError):
    pass


@dataclass(frozen=True)
class Strata:
    """How a source's episodes are stratified for `--demos`: one level per entry of
    `EpisodeRef.stratum`, outermost first, each with weights per value (missing: 1.0).
    `Strata()` is unstratified: the order is the keyed hash alone."""

    levels: tuple[str, ...] = ()
    weights: tuple[Mapping[Any, float], ...] = ()

    def weight(self, level: int, value: Any) -> float:
        return self.weights[level].get(value, 1.0) if level < len(self.weights) else 1.0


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


def priority_order(refs: Sequence[EpisodeRef], seed: int = 0, strata: Strata = Strata()) -> list[EpisodeRef]:
    """All episodes in the order `--demos` takes them: the first N are the N-subset.

    Level by level, as the paper subsamples ClevrSkills: the values of the outer level take turns
    by their weights (task groups: equal turns), and inside each value the next level does the
    same (object counts 1:2:1), so every prefix keeps each level's shares within one episode.
    """
    return _order(list(refs), 0, seed, strata)


def _order(refs: list[EpisodeRef], level: int, seed: int, strata: Strata) -> list[EpisodeRef]:
    if level >= len(strata.levels):
        return sorted(refs, key=lambda r: _rank(seed, r.key))
    parts: dict[Any, list[EpisodeRef]] = defaultdict(list)
    for ref in refs:
        parts[ref.stratum[level]].append(ref)
    inner = {v: _order(members, level + 1, seed, strata) for v, members in parts.items()}
    turns = _interleave({v: strata.weight(level, v) for v in parts}, {v: len(m) for v, m in inner.items()})
    taken = dict.fromkeys(parts, 0)
    out: list[EpisodeRef] = []
    for v in turns:
        out.append(inner[v][taken[v]])
        taken[v] += 1
    return out


def select(refs: Sequence[EpisodeRef], demos: int | None, seed: int = 0, strata: Strata = Strata()) -> list[EpisodeRef]:
    """The `--demos` subset (all episodes when demos is None), in key order for the output."""
    if demos is None:
        return sorted(refs, key=lambda r: natural_key(r.key))
    if demos <= 0:
        raise SubsetTooLarge(f"--demos must be positive, got {demos}")
    if demos > len(refs):
        raise SubsetTooLarge(f"--demos {demos} exceeds the {len(refs)} usable episodes in the input")
    chosen = priority_order(refs, seed, strata)[:demos]
    return sorted(chosen, key=lambda r: natural_key(r.key))


def natural_key(key: str) -> tuple:
    """'traj_2' before 'traj_10'."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", key))


def composition(refs: Sequence[EpisodeRef], strata: Strata = Strata()) -> dict[str, Any]:
    """The counts of a set of episodes nested by the strata's levels ({group: {num_objects: n}}
    for ClevrSkills), or {"all": n} when the source has none; for summaries and the manifest."""
    if not strata.levels:
        return {"all": len(refs)}
    return _nest(list(refs), 0, len(strata.levels))


def _nest(refs: list[EpisodeRef], level: int, depth: int) -> Any:
    if level == depth:
        return len(refs)
    parts: dict[str, list[EpisodeRef]] = defaultdict(list)
    for r in refs:
        parts[str(r.stratum[level])].append(r)
    return {v: _nest(parts[v], level + 1, depth) for v in sorted(parts)}
