"""Shared fixtures: small ClevrSkills-layout inputs written to tmp dirs, and a CLI runner."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from annotate.synth import clevrskills_kinematic as kinematic

# One episode per task group and object count the paper uses, plus one more place-on-top.
SMALL_COMPOSITION = {"place-next-to": {2: 1, 3: 1}, "place-on-top": {2: 1, 3: 1}, "stack-tower": {3: 1, 4: 1}}


@pytest.fixture(scope="session")
def clevr_input(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six kinematic ClevrSkills episodes with base-camera videos (read-only: copy to modify)."""
    root = tmp_path_factory.mktemp("clevr_input")
    kinematic.write_dataset(root, SMALL_COMPOSITION, seed=7, video_size=64)
    return root


@pytest.fixture()
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture(autouse=True)
def _no_network_no_analytics(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")
    os.environ.setdefault("PYTHONHASHSEED", "0")


def invoke(runner: CliRunner, *args: str):
    """Run `annotate ARGS` in-process; returns the click Result (exit_code, output)."""
    from cli import app

    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)
