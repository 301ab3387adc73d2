"""A worker killed from outside (the OOM killer, SIGKILL) costs that episode, never the run.

Kills at three moments: the first episode, one in the middle, the last. Killed once, the episode
is retried alone and the dataset equals an undisturbed run; killed again, it alone is rejected
with the signal, and the run exits 3 with the rest annotated.
"""

from __future__ import annotations

import filecmp
import io
from dataclasses import replace
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from annotate.shards.dataset import data_files, read_manifest
from annotate.labels.motion import MotionThresholds
from annotate.pipeline import print_summary, run
from annotate.sources.clevrskills import source as clevr
from annotate.sources.clevrskills.objects import dataset_objects
from annotate.subset import select
from conftest import invoke
from helpers_bombs import Killer, hold_spec

OPTIONS = clevr.ClevrSkillsOptions(images="none", thresholds=MotionThresholds())


def _run(clevr_input: Path, out: Path, hold: Path, victim: str, kills: int, workers: int = 2):
    refs, listing_rejects = clevr.list_episodes(clevr_input)
    selected = select(refs, None, 0)
    hold.mkdir(exist_ok=True)
    killer = Killer(hold)
    killer.start()
    buf = io.StringIO()
    console = Console(file=buf, width=200)
    try:
        options = replace(OPTIONS, objects=dataset_objects(selected))  # the object slots, as the command builds them
        summary = run(hold_spec(options, hold, (victim,), kills), selected, out, workers=workers, listed=len(refs),
                      listing_rejects=listing_rejects, selection={"demos": None, "seed": 0},
                      input_path=clevr_input, command="annotate clevrskills (kill test)", console=console, progress=False,
                      max_worker_mb=1024)
        print_summary(summary, console)
    finally:
        killer.stop()
    return summary, buf.getvalue(), killer.kills


def _keys(clevr_input: Path) -> list[str]:
    refs, _ = clevr.list_episodes(clevr_input)
    return [r.key for r in select(refs, None, 0)]


@pytest.fixture(scope="module")
def reference(clevr_input, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref"
    res = invoke(CliRunner(), "clevrskills", "--input", clevr_input, "--out", out,
                 "--workers", "1", "--images", "none", "--quiet")
    assert res.exit_code == 0, res.output
    return out


MOMENTS = {"early": 0, "mid": 2, "last": -1}


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_killed_once_the_episode_is_retried_and_the_dataset_is_unchanged(moment, clevr_input, reference, tmp_path):
    victim = _keys(clevr_input)[MOMENTS[moment]]
    out = tmp_path / "out"
    summary, text, kills = _run(clevr_input, out, tmp_path / "hold", victim, kills=1)
    assert [k for k, _ in kills] == [victim]
    assert summary.exit_code == 0 and summary.annotated == 6, text
    assert "Traceback" not in text
    for a, b in zip(data_files(reference), data_files(out), strict=True):
        assert filecmp.cmp(a, b, shallow=False), f"{b} differs from the undisturbed run"


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_killed_twice_the_episode_alone_is_rejected(moment, clevr_input, tmp_path):
    keys = _keys(clevr_input)
    victim = keys[MOMENTS[moment]]
    out = tmp_path / "out"
    summary, text, kills = _run(clevr_input, out, tmp_path / "hold", victim, kills=2)
    assert [k for k, _ in kills] == [victim, victim]
    assert summary.exit_code == 3, text
    assert summary.annotated == 5 and summary.rejected == 1
    assert "Traceback" not in text
    (reject,) = read_manifest(out)["rejects"]
    assert reject["episode"] == victim and reject["file"] == str(clevr_input / victim)
    assert "signal 9, SIGKILL" in reject["reason"] and "twice" in reject["reason"] and "1024 MB" in reject["reason"]
    assert victim in text and "signal 9" in text
    # The rerun of the same command finds the run complete: nothing is redone or duplicated.
    again, text2, kills2 = _run(clevr_input, out, tmp_path / "hold2", victim, kills=2)
    assert again.already_complete and again.exit_code == 3 and not kills2
