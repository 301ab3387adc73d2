"""Progress inside episodes: step reports from any process reach the parent; rates never read 0.0."""

from __future__ import annotations

import multiprocessing
import os
import time
from pathlib import Path

from typer.testing import CliRunner

from annotate import progress
from annotate.progress import StepChannel, listening, rate_text, report


def _episode(total: int) -> int:
    for i in range(total):
        report(i, total)
        time.sleep(0.002)
    report(total, total)
    return total


def test_report_is_a_no_op_when_nobody_listens(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv(progress.ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    report(1, 10)
    assert not list(tmp_path.rglob("*"))


def test_steps_of_pool_workers_are_credited_once_each(tmp_path: Path) -> None:
    seen = []
    folder = tmp_path / ".staging" / "progress"
    with listening(folder, seen.append):
        assert os.environ[progress.ENV] == str(folder)
        with multiprocessing.get_context("spawn").Pool(2) as pool:
            assert pool.map(_episode, [300, 200, 100]) == [300, 200, 100]
        time.sleep(3 * progress.INTERVAL_S)
    assert progress.ENV not in os.environ and not folder.exists()
    assert seen, "the parent polled"
    last = seen[-1]
    assert last.running == 0 and last.done == 0
    # every episode's steps are credited: at the end, or when its process moved on to the next one
    assert last.finished_steps == 600 and last.finished == 3
    assert any(s.done > 0 for s in seen), "steps were seen while episodes ran"


def test_channel_ignores_garbage_and_counts_a_missed_end(tmp_path: Path) -> None:
    (tmp_path / "junk.json").write_text("{not json")
    (tmp_path / "a.json").write_text('{"done": 5, "total": 10}')
    channel = StepChannel(tmp_path)
    s = channel.poll()
    assert (s.done, s.total, s.running, s.finished_steps) == (5, 10, 1, 0)
    (tmp_path / "a.json").write_text('{"done": 1, "total": 7}')  # the next episode started before a poll saw the end
    s = channel.poll()
    assert (s.done, s.total, s.finished_steps, s.finished) == (1, 7, 10, 1)


def test_rates_below_one_per_second_read_as_seconds_each() -> None:
    assert rate_text(1, 22.0, "episode") == "22.0 s/episode"
    assert rate_text(30, 10.0, "episode") == "3.0 episodes/s"
    assert rate_text(0, 5.0, "episode") == "-"


def test_a_slow_run_never_prints_a_zero_rate(tmp_path: Path) -> None:
    from cli import app

    res = CliRunner().invoke(app, ["clevrskills", "--demos", "1", "--images", "none", "--workers", "1",
                                   "--out", str(tmp_path / "o")], terminal_width=120)
    assert res.exit_code == 0, res.output
    assert "0.0 episodes/s" not in res.output
    assert "episodes/s" in res.output or "s/episode" in res.output
