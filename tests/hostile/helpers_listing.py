"""Shared by the hostile-input tests of listing, paths, options and Ctrl-C: build a good input
beside a bad episode in a temp dir, run the CLI, and check the outcome the issue asks for (the
exit code, the offending file named, no traceback, the good episodes annotated)."""

from __future__ import annotations

import filecmp
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "data_samples"
FAST = ("--workers", "1", "--quiet", "--images", "none")


def invoke(*args: object):
    """`annotate ARGS` in-process; an exception escaping the CLI fails the test (no traceback)."""
    from cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def run_subprocess(*args: object, timeout: float = 120) -> subprocess.CompletedProcess:
    """`annotate ARGS` in a child process, for inputs that could hang a run (a FIFO)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-c", "from cli import main; main()", *map(str, args)]
    return subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def flat(text: str) -> str:
    """Output without whitespace: rich wraps long paths and messages at the console width."""
    return "".join(text.split())


def assert_outcome(output: str, exit_code: int, want: int, named: str | Path, *also: str) -> None:
    assert exit_code == want, f"exit {exit_code}, expected {want}:\n{output}"
    assert "Traceback" not in output, output
    for text in (str(named), *also):
        assert flat(text) in flat(output), f"{text!r} not in the output:\n{output}"


def manifest(out: Path) -> dict:
    return json.loads((out / "meta" / "manifest.json").read_text())


def assert_annotated(out: Path, annotated: int, rejected_file: str | Path | None = None) -> dict:
    """The run finished with `annotated` good episodes; the rejected one is named in the manifest."""
    m = manifest(out)
    assert m["counts"]["annotated"] == annotated, m["counts"]
    if rejected_file is not None:
        assert any(flat(str(rejected_file)) in flat(r["file"] + r["reason"]) for r in m["rejects"]), m["rejects"]
    return m


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


def plain_input(tmp: Path) -> Path:
    """The bundled plain recordings (3 episodes: csv, parquet, csv, each with an mp4)."""
    return copy_tree(SAMPLES / "teleop" / "plain", tmp / "plain")


def lerobot_v3_input(tmp: Path) -> Path:
    return copy_tree(SAMPLES / "teleop" / "lerobot_v3", tmp / "lerobot_v3")


def lerobot_v21_input(tmp: Path, n: int = 3) -> Path:
    from annotate.synth import teleop as synthetic

    return synthetic.write_lerobot_v21(tmp / "lerobot_v21", [synthetic.synthesize(i) for i in range(n)], camera_kind=None)


def write_records(root: Path, records: list) -> None:
    """Replace the plain input's episodes file by episodes.jsonl with these records."""
    for name in ("episodes.jsonl", "episodes.json", "episodes.csv"):
        (root / name).unlink(missing_ok=True)
    (root / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def read_records(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "episodes.jsonl").read_text().splitlines() if line.strip()]


def deep_json(depth: int = 100_000) -> str:
    return "[" * depth + "]" * depth


NOT_UTF8 = b'{"prompts": ["place the \xff\xfe cube"], "textures": {}}'


def dataset_files(out: Path) -> list[Path]:
    """The files two runs must agree on byte for byte (the manifest holds run times)."""
    return sorted(p for p in out.rglob("*") if p.is_file() and p.name != "manifest.json" and ".staging" not in p.parts)


def assert_same_dataset(a: Path, b: Path) -> None:
    fa, fb = dataset_files(a), dataset_files(b)
    assert [p.relative_to(a) for p in fa] == [p.relative_to(b) for p in fb]
    for x, y in zip(fa, fb):
        assert filecmp.cmp(x, y, shallow=False), f"{x} differs from {y}"
