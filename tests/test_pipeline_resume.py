"""Atomic, resumable, deterministic: kill a run anywhere, rerun, get the same shards."""

from __future__ import annotations

import filecmp
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from annotate.shards.dataset import data_files
from annotate.synth import clevrskills_kinematic as kinematic
from conftest import invoke

META = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet")


def _same_dataset(a: Path, b: Path) -> None:
    fa, fb = data_files(a), data_files(b)
    assert [p.relative_to(a) for p in fa] == [p.relative_to(b) for p in fb]
    for x, y in zip(fa, fb):
        assert filecmp.cmp(x, y, shallow=False), f"{x} differs from {y}"
    for rel in META:
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel


def test_identical_for_any_worker_count(clevr_input, tmp_path, runner):
    for w in ("1", "2"):
        res = invoke(runner, "clevrskills", "--input", clevr_input, "--out", tmp_path / f"w{w}", "--workers", w,
                     "--image-size", "32", "--file-mb", "0.01", "--quiet")
        assert res.exit_code == 0, res.output
    assert len(data_files(tmp_path / "w1")) > 1  # several files, episodes split across them
    _same_dataset(tmp_path / "w1", tmp_path / "w2")


def test_rerun_is_a_no_op_and_changed_options_are_refused(clevr_input, tmp_path, runner):
    out = tmp_path / "out"
    args = ("clevrskills", "--input", clevr_input, "--out", out, "--workers", "1", "--images", "none", "--quiet")
    assert invoke(runner, *args).exit_code == 0
    before = {p: p.stat().st_mtime_ns for p in data_files(out)}
    res = invoke(runner, *args)
    assert res.exit_code == 0 and "already complete" in " ".join(res.output.split())
    assert {p: p.stat().st_mtime_ns for p in data_files(out)} == before
    res = invoke(runner, *args, "--close-cm", "2")
    assert res.exit_code == 2 and "--overwrite" in res.output
    assert invoke(runner, *args, "--close-cm", "2", "--overwrite").exit_code == 0
    assert json.loads((out / "meta/manifest.json").read_text())["options"]["close_cm"] == 2.0


def test_killed_run_resumes_to_the_same_shards(tmp_path, runner):
    src = tmp_path / "in"
    kinematic.write_dataset(src, {"place-on-top": {2: 10}, "stack-tower": {3: 10}}, seed=0, video_size=64)
    ref = tmp_path / "ref"
    assert invoke(runner, "clevrskills", "--input", src, "--out", ref, "--workers", "1", "--image-size", "32", "--quiet").exit_code == 0

    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "from cli import main; main()", "clevrskills", "--input", str(src), "--out", str(out),
           "--workers", "2", "--image-size", "32", "--quiet"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    staged = out / ".staging" / "episodes"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(staged.glob("*.json"))) < 6:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole process group, workers included
    proc.wait()
    done = len(list(staged.glob("*.json")))
    assert 0 < done < 20, f"kill landed outside the run ({done} staged)"
    assert not (out / "meta" / "manifest.json").exists()

    res = invoke(runner, "clevrskills", "--input", src, "--out", out, "--workers", "2", "--image-size", "32")
    assert res.exit_code == 0, res.output
    manifest = json.loads((out / "meta/manifest.json").read_text())
    assert manifest["run"]["resumed_episodes"] >= done - 2  # those committed before the kill
    assert manifest["counts"]["annotated"] == 20
    assert not (out / ".staging").exists()
    _same_dataset(ref, out)
