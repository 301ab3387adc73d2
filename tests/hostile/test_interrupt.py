"""Ctrl-C (issue 11, part 8): the run says how far it got and how to resume, exits 130 with no
traceback (workers included), and the rerun ends with the same bytes as an uninterrupted run."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from annotate.synth import clevrskills_kinematic as kinematic
from helpers_listing import REPO, assert_same_dataset, invoke

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def twenty(tmp_path_factory):
    src = tmp_path_factory.mktemp("twenty")
    kinematic.write_dataset(src, {"place-on-top": {2: 10}, "stack-tower": {3: 10}}, seed=3, video_size=64)
    return src


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_reports_progress_exits_130_and_the_rerun_is_identical(twenty, tmp_path, workers):
    args = ("clevrskills", "--input", twenty, "--workers", workers, "--image-size", "32", "--quiet")
    ref = tmp_path / "ref"
    assert invoke(*args, "--out", ref).exit_code == 0

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-c", "from cli import main; main()", *map(str, args), "--out", str(out)]
    # its own session, as a terminal's foreground job: Ctrl-C reaches every process of the group
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    staged = out / ".staging" / "episodes"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(staged.glob("*.json"))) < 4 and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    output = stdout + stderr
    assert proc.returncode == 130, output
    assert "Traceback" not in output, output
    m = re.search(r"(\d+)\s+of\s+20\s+episodes\s+staged", " ".join(output.split()))
    assert m, output
    assert "run the same command again" in " ".join(output.split())
    assert 0 < int(m.group(1)) < 20, f"Ctrl-C landed outside the run: {output}"
    assert int(m.group(1)) == len(list(staged.glob("*.json")))
    assert not list(out.rglob("*.tmp*")) and not (out / "meta" / "manifest.json").exists()

    res = invoke(*args, "--out", out)
    assert res.exit_code == 0, res.output
    assert_same_dataset(ref, out)


def test_a_lost_keyboard_interrupt_still_stops_the_run():
    """Ctrl-C whose KeyboardInterrupt a library swallows: the run stops at the next episode anyway."""
    from annotate import interrupt
    from annotate.executors.base import map_unordered
    from annotate.executors.local import InlineExecutor

    previous = signal.getsignal(signal.SIGINT)
    interrupt.install()
    seen = []

    def work(item, _):
        if item == 1:
            try:  # Ctrl-C lands inside a library that catches everything
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1)
            except KeyboardInterrupt:
                pass
        seen.append(item)
        return item

    try:
        with InlineExecutor() as ex, pytest.raises(KeyboardInterrupt):
            list(map_unordered(ex, work, list(range(5)), ex.context(None), chunk=5))
        assert seen == [0, 1]
    finally:
        signal.signal(signal.SIGINT, previous)
        interrupt._requested = False
