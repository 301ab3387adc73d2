"""A non-editable install carries prompts/, schemas/ and the samples: it works from any folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_resources_and_runs_elsewhere(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", wheel_dir, ROOT],
                   check=True, cwd=tmp_path)
    (wheel,) = wheel_dir.glob("hyt_annotate-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "cli.py" in names
    assert "annotate/prompts/task_prompt.j2" in names and "annotate/prompts/clevrskills/subtask.j2" in names
    assert "annotate/schemas/frame.json" in names and "annotate/schemas/manifest.schema.json" in names
    assert any(n.startswith("annotate/data_samples/clevrskills/") and n.endswith("rgb.mp4") for n in names)

    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", target, wheel], check=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(target)
    code = "import sys; from cli import main; sys.argv = ['annotate', 'clevrskills', '--images', 'none', '--quiet', '--workers', '1']; main()"
    res = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    probe = subprocess.run([sys.executable, "-c", "import annotate, sys; print(annotate.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True)
    assert probe.stdout.startswith(str(target))  # the installed copy ran, not the checkout
    info = json.loads((work / "annotations/clevrskills/meta/info.json").read_text())
    assert info["total_episodes"] >= 6
