"""`annotate hyt preview`: the samples as training makes them, and errors that say what to do."""

from __future__ import annotations

import json
from pathlib import Path

from hyt_fixtures import *  # noqa: F403
from typer.testing import CliRunner

from annotate.hyt import HyTDataset
from annotate.hyt.samples import describe
from cli import app


def preview(*args: str):
    return CliRunner().invoke(app, ["hyt", "preview", *args])


def test_preview_prints_n_samples_with_their_modality_formats(cs_dataset: Path) -> None:
    result = preview(str(cs_dataset), "-n", "8")
    assert result.exit_code == 0, result.output
    out = result.output
    assert sum(1 for line in out.splitlines() if line.startswith("#")) == 8
    assert out.count("  prompt  ") == 8 and out.count("  bins    ") == 8
    frames = json.loads((cs_dataset / "meta" / "info.json").read_text())["total_frames"]
    assert f"8 sample(s) of {frames} frames in 6 episodes" in out
    assert "act 0.25, think 0.50, follow 0.25" in out
    lines = out.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("#"):
            modality = line.split()[1]
            assert lines[i + 1].startswith("  prompt  ") and lines[i + 1].endswith(f"<{modality}>")


def test_preview_json_is_exactly_what_the_dataset_yields(cs_dataset: Path) -> None:
    result = preview(str(cs_dataset), "-n", "5", "--json", "--seed", "3", "--epoch", "2")
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.output.splitlines() if line.startswith("{")]
    ds = HyTDataset(cs_dataset, processor=None, seed=3, epoch=2)
    expected = [describe(s, ds.action_tokenizer) for s, _ in zip(ds, range(5))]
    assert rows == json.loads(json.dumps(expected))


def test_preview_forced_modality_and_dataset_order(cs_dataset: Path) -> None:
    result = preview(str(cs_dataset), "-n", "4", "--modality", "follow", "--no-shuffle", "--json")
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.output.splitlines() if line.startswith("{")]
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    assert all(r["modality"] == "follow" and r["prompt"].endswith("<follow>") for r in rows)


def test_preview_with_a_saved_processor_shows_the_loss_tokens(cs_dataset: Path, tiny_proc, tmp_path: Path) -> None:
    tiny_proc.save_pretrained(tmp_path / "proc")
    result = preview(str(cs_dataset), "-n", "3", "--modality", "think", "--processor", str(tmp_path / "proc"), "--json")
    assert result.exit_code == 0, result.output
    for row in (json.loads(line) for line in result.output.splitlines() if line.startswith("{")):
        model = row["model"]
        assert model["image_tokens"] == tiny_proc.image_seq_length
        assert model["loss_tokens"][-1] == "<eos>"
        actions = model["loss_tokens"][-8:-1]
        assert all(t.startswith("<loc") or t.startswith("<seg") for t in actions)
        assert tiny_proc.tokenizer.convert_tokens_to_string(model["loss_tokens"][:-8]) == row["thought"]


def test_preview_errors_say_what_to_do(cs_dataset: Path, tmp_path: Path) -> None:
    bad = preview(str(cs_dataset), "--weights", "act=0.5,think=0.2")
    assert bad.exit_code == 2 and "sum to 0.7" in bad.output
    bad = preview(str(cs_dataset), "--weights", "act:1")
    assert bad.exit_code == 2 and "NAME=PROBABILITY" in bad.output
    missing = preview(str(tmp_path))
    assert missing.exit_code == 2 and "annotate clevrskills --out" in missing.output
    help_text = CliRunner().invoke(app, ["hyt", "preview", "--help"]).output
    assert "annotate hyt preview runs/cs3000 -n 8" in help_text
