"""Unusable options and outputs (issue 11, part 5): exit 2 before anything is written for options
no run can use; an --out that is read-only, inside a file or on a full disk gets a message
naming the path and the cause (exit 2, or 1 when the disk fills mid-run with episodes staged),
keeps what was staged, and the rerun after freeing space equals an uninterrupted run."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from helpers_listing import FAST, SAMPLES, assert_outcome, assert_same_dataset, invoke, manifest

CASES = [
    ("clevrskills", ("--workers", "0"), "--workers"),
    ("clevrskills", ("--workers", "-3"), "--workers"),
    ("clevrskills", ("--file-mb", "0"), "--file-mb"),
    ("clevrskills", ("--file-mb", "-1"), "--file-mb"),
    ("clevrskills", ("--file-mb", "nan"), "--file-mb"),
    ("clevrskills", ("--file-mb", "inf"), "--file-mb"),
    ("clevrskills", ("--axis-cm", "-1"), "--axis-cm"),
    ("clevrskills", ("--axis-cm", "nan"), "--axis-cm"),
    ("clevrskills", ("--close-cm", "0"), "--close-cm"),
    ("clevrskills", ("--demos", "0"), "--demos"),
    ("teleop", ("--keyframe-cm", "nan"), "--keyframe-cm"),
    ("teleop", ("--fps-out", "nan"), "--fps-out"),
    ("teleop", ("--fps-in", "-60"), "--fps-in"),
    ("teleop", ("--max-gap-s", "-1"), "--max-gap-s"),
    ("teleop", ("--still-mm", "-1"), "--still-mm"),
    ("teleop", ("--still-deg", "nan"), "--still-deg"),
    ("teleop", ("--gripper-open-value", "nan"), "--gripper-open-value"),
    ("teleop", ("--file-mb", "nan"), "--file-mb"),
    ("teleop", ("--workers", "0"), "--workers"),
    ("libero", ("--workers", "0"), "--workers"),
    ("libero", ("--file-mb", "nan"), "--file-mb"),
    ("libero", ("--axis-cm", "-2"), "--axis-cm"),
]


@pytest.mark.parametrize("command, args, flag", CASES, ids=[f"{c}{''.join(a)}" for c, a, _ in CASES])
def test_unusable_option_is_a_usage_error_before_anything_is_written(tmp_path, command, args, flag):
    out = tmp_path / "out"
    res = invoke(command, "--out", out, "--quiet", *args)
    assert_outcome(res.output, res.exit_code, 2, flag)
    assert not out.exists()


def test_out_is_a_file(tmp_path):
    out = tmp_path / "out.txt"
    out.write_text("notes")
    res = invoke("clevrskills", "--out", out, *FAST)
    assert_outcome(res.output, res.exit_code, 2, out, "is a file")
    assert out.read_text() == "notes"


def test_out_inside_a_file(tmp_path):
    parent = tmp_path / "notes.txt"
    parent.write_text("notes")
    out = parent / "run"
    res = invoke("clevrskills", "--out", out, *FAST)
    assert_outcome(res.output, res.exit_code, 2, parent, "Not a directory", "choose a writable folder")


# --------------------------------------------------------------------------- real mounts (root only)


def _mount(where: Path, options: str) -> None:
    where.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip()})")


def _umount(where: Path) -> None:
    subprocess.run(["umount", str(where)], check=False)
    if os.path.ismount(where):  # still busy (a memory-mapped staged file not yet collected): detach it
        subprocess.run(["umount", "-l", str(where)], check=False)


@pytest.fixture()
def mount_point(tmp_path):
    where = tmp_path / "mnt"
    yield where
    if os.path.ismount(where):
        _umount(where)


@pytest.mark.parametrize("inside", [False, True])
def test_read_only_out(mount_point, inside):
    _mount(mount_point, "ro,size=1m")
    out = mount_point / "run" if inside else mount_point
    res = invoke("clevrskills", "--out", out, *FAST)
    assert_outcome(res.output, res.exit_code, 2, out, "Read-only file system")


def test_disk_filling_mid_run_keeps_what_was_staged_and_the_rerun_is_identical(mount_point, tmp_path):
    src = SAMPLES / "clevrskills"
    ref = tmp_path / "ref"
    args = ("--workers", "1", "--quiet", "--image-size", "64")
    assert invoke("clevrskills", "--input", src, "--out", ref, *args).exit_code == 0

    _mount(mount_point, "size=512k")  # a quarter of what the run needs (staging plus the dataset)
    out = mount_point / "run"
    res = invoke("clevrskills", "--input", src, "--out", out, *args)
    assert_outcome(res.output, res.exit_code, 1, out, "disk is full", "run the same command again")
    staged = sorted((out / ".staging" / "episodes").glob("*.json"))
    assert staged, "the staged episodes were lost"
    assert not list(out.rglob("*.tmp*")), "a half-written file was left behind"
    assert not (out / "meta" / "manifest.json").exists()

    subprocess.run(["mount", "-o", "remount,size=16m", str(mount_point)], check=True)  # free space
    res = invoke("clevrskills", "--input", src, "--out", out, *args)
    assert res.exit_code == 0, res.output
    assert manifest(out)["run"]["resumed_episodes"] >= len(staged) - 1
    assert_same_dataset(ref, out)
