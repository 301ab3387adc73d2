"""The teleop summary's counts, summed file by file over meta/episodes (no dict per episode)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from annotate.sources.teleop.summary import filtered_counts


def _file(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), path)


def _row(steps: int, filtered: int, attempts: int, fps: float, words: str | None = None, cycles: int | None = None) -> dict:
    row = {"hyt/resampled_steps": steps, "hyt/no_motion_filtered": filtered, "hyt/grasp_attempts": attempts,
           "hyt/fps_in": fps}
    if words is not None or cycles is not None:
        row |= {"hyt/task_words": words, "hyt/num_cycles": cycles}
    return row


def test_counts_add_up_over_every_meta_episodes_file(tmp_path: Path) -> None:
    meta = tmp_path / "meta/episodes/chunk-000"
    _file(meta / "file-000.parquet", [_row(10, 2, 1, 30.04, "parsed", 2), _row(20, 0, 3, 29.96, None, None),
                                      _row(5, 1, 1, 15.0, "", 0)])
    _file(meta / "file-001.parquet", [_row(7, 7, 2, 15.0)])  # an older layout: no task words, no cycles
    _file(meta / "file-002.parquet", [{"episode_index": 0}])  # not ours: left out
    c = filtered_counts(tmp_path)
    assert (c.episodes, c.resampled_steps, c.no_motion_filtered, c.retried_grasps) == (4, 42, 10, 2)
    assert c.fps_in == (15.0, 30.0)
    assert c.task_words == {"parsed": 1, "paper": 3}  # missing or empty wording: the paper's
    assert (c.cycles, c.multi_cycle) == (2 + 1 + 1 + 1, 1)  # 0 or missing cycles count as one
