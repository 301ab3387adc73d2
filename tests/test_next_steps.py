"""Every printed `next: ...` runs exactly as printed and succeeds (exit 0)."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytestmark = pytest.mark.sim


def _next_step(output: str) -> list[str]:
    lines = [line for line in output.splitlines() if line.startswith("next: ")]
    assert len(lines) == 1, output
    args = shlex.split(lines[0].removeprefix("next: "))
    assert args[0] == "annotate", lines[0]
    return args[1:]


def test_state_only_generate_hands_over_a_working_annotate(tmp_path: Path) -> None:
    """generate --images none used to print an annotate command that rejected every demo (no rgb.mp4)."""
    from annotate.sim.generate import _WORKER
    from cli import app

    runner = CliRunner()
    saved = dict(_WORKER)  # --workers 1 builds the simulator in this process
    try:
        gen = runner.invoke(app, ["clevrskills", "generate", "--task", "place-on-top", "--objects", "2", "--demos", "1",
                                  "--seed", "3", "--images", "none", "--workers", "1", "--quiet",
                                  "--out", str(tmp_path / "a very long folder name" / ("x" * 60) / "demos")],
                            terminal_width=80)
    finally:
        _WORKER.clear()
        _WORKER.update(saved)
    assert gen.exit_code == 0, gen.output
    step = _next_step(gen.output)
    assert "--images" in step and "none" in step
    res = runner.invoke(app, step, terminal_width=80)
    assert res.exit_code == 0, res.output
    out = Path(step[step.index("--out") + 1])
    assert runner.invoke(app, ["validate", str(out)]).exit_code == 0
