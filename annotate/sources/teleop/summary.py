"""The teleop lines of the end-of-run summary, read back from the dataset just written.

Reading them from meta/episodes (rather than from the run's memory) gives the same figures for a
fresh run, a resumed one and one that finds its dataset already complete.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from rich.console import Console

from annotate.sources.teleop.source import TeleopOptions


@dataclass(frozen=True)
class TeleopCounts:
    episodes: int
    resampled_steps: int
    no_motion_filtered: int
    retried_grasps: int  # episodes whose grasp came after a failed attempt
    fps_in: tuple[float, ...]  # distinct detected recording rates
    task_words: dict[str, int]  # episodes per wording (paper, llm, parsed, neutral)
    multi_cycle: int  # episodes with more than one pick-and-place
    cycles: int


def filtered_counts(out: Path | str) -> TeleopCounts:
    """The counts, summed one meta/episodes file at a time with Arrow compute: at 1M episodes a
    Python dict per episode would be the largest thing the driver ever held."""
    import pyarrow.compute as pc

    from annotate.shards.store import open_store

    store = open_store(out)
    keys = sorted(k for k in store.list("meta/episodes") if k.endswith(".parquet"))
    cols = ["hyt/resampled_steps", "hyt/no_motion_filtered", "hyt/grasp_attempts", "hyt/fps_in"]
    optional = ["hyt/task_words", "hyt/num_cycles"]
    episodes = resampled = filtered = retried = multi = cycles = 0
    fps: set[float] = set()
    words: dict[str, int] = {}
    for key in keys:
        with store.open_input(key) as f:
            pf = pq.ParquetFile(f)
            names = pf.schema_arrow.names
            if not all(c in names for c in cols):
                continue
            t = pf.read(columns=cols + [c for c in optional if c in names])
        episodes += t.num_rows
        resampled += pc.sum(t["hyt/resampled_steps"]).as_py() or 0
        filtered += pc.sum(t["hyt/no_motion_filtered"]).as_py() or 0
        retried += pc.sum(pc.greater(t["hyt/grasp_attempts"], 1).cast("int64")).as_py() or 0
        fps |= {round(v, 1) for v in pc.unique(t["hyt/fps_in"]).to_pylist()}
        n_cycles = (pc.fill_null(t["hyt/num_cycles"], 1) if "hyt/num_cycles" in names
                    else pa.chunked_array([pa.array([1] * t.num_rows, pa.int64())]))
        n_cycles = pc.if_else(pc.equal(n_cycles, 0), 1, n_cycles)  # `or 1`: 0 counts as one, as before
        cycles += pc.sum(n_cycles).as_py() or 0
        multi += pc.sum(pc.greater(n_cycles, 1).cast("int64")).as_py() or 0
        forms = (pc.fill_null(t["hyt/task_words"], "paper") if "hyt/task_words" in names
                 else pa.chunked_array([pa.array(["paper"] * t.num_rows)]))
        forms = pc.if_else(pc.equal(forms, ""), "paper", forms)
        for entry in pc.value_counts(forms).to_pylist():
            words[entry["values"]] = words.get(entry["values"], 0) + entry["counts"]
    return TeleopCounts(episodes=episodes, resampled_steps=resampled, no_motion_filtered=filtered,
                        retried_grasps=retried, fps_in=tuple(sorted(fps)), task_words=words, multi_cycle=multi,
                        cycles=cycles)


def print_teleop_summary(counts: TeleopCounts, kind: str, options: TeleopOptions, console: Console) -> None:
    share = counts.no_motion_filtered / counts.resampled_steps if counts.resampled_steps else 0.0
    rates = ", ".join(f"{r:g}" for r in counts.fps_in) or "-"
    requested = options.fps_requested if options.fps_requested is not None else options.fps_out
    capped = f" (the input's rate: --fps-out {requested:g} would upsample it)" if options.fps_out < requested else ""
    console.print(f"  input {kind}; resampled {rates} Hz -> {options.fps_out:g} Hz{capped}")
    forms = ", ".join(f"{counts.task_words[f]} {f}" for f in ("paper", "llm", "parsed", "neutral") if counts.task_words.get(f))
    console.print(f"  task words: {forms or '-'}")
    console.print(f"  pick-and-place cycles: {counts.cycles} in {counts.episodes} episodes "
                  f"({counts.multi_cycle} with more than one)")
    console.print(f"  no-motion steps filtered: {counts.no_motion_filtered} of {counts.resampled_steps} resampled steps ({share:.1%})")
    console.print(f"  episodes with a retried grasp: {counts.retried_grasps} of {counts.episodes}")
    units = f"; joint units {options.joints.units} ({options.joints.match.split(' (')[0]})" if options.joints else ""
    console.print(f"  end effector: {options.ee_source}{units}")
