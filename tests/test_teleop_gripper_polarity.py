"""The teleop gripper's polarity and range come from the data: a LeRobot v3.0 set logged 0 = open,
1 = closed annotates without flags, an 0..850 logger too, an ambiguous set is a usage error naming
the flags, the flags still override, and the inferred values enter the run's options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from annotate.sources.teleop.gripper_polarity import AmbiguousGripper, EpisodeGripper, infer_range
from annotate.synth import teleop as synthetic
from cli import app

runner = CliRunner()


def _run(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, ["teleop", *args, "--workers", "1", "--images", "none", "--quiet"])
    return result.exit_code, " ".join(result.output.split())


def _episodes(seeds: range, flip: set[int] = frozenset()) -> list[synthetic.SyntheticEpisode]:
    """Synthetic demos (two with a failed grasp); `flip` those whose gripper reads 0 = open, 1 = closed."""
    eps = []
    for i, seed in enumerate(seeds):
        ep = synthetic.synthesize(seed, failed_attempts=1 if i % 2 else 0, image_size=None)
        if i in flip:
            ep.gripper = 1.0 - ep.gripper
        eps.append(ep)
    return eps


def _manifest(out: Path) -> dict:
    return json.loads((out / "meta" / "manifest.json").read_text())


def _keyframes(out: Path) -> list[tuple[int, ...]]:
    rows = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    return [tuple(r[f"hyt/{k}_step"] for k in ("near_grasp", "grasp", "near_release", "release")) for r in rows]


@pytest.fixture(scope="module")
def flipped_and_canonical(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("polarity")
    flipped = synthetic.write_lerobot_v30(tmp / "closed_is_one", _episodes(range(40, 44), flip={0, 1, 2, 3}), camera_kind=None)
    canonical = synthetic.write_lerobot_v30(tmp / "open_is_one", _episodes(range(40, 44)), camera_kind=None)
    return flipped, canonical


def test_a_zero_open_lerobot_set_annotates_without_flags(flipped_and_canonical, tmp_path: Path) -> None:
    flipped, canonical = flipped_and_canonical
    code, output = _run("--input", str(flipped), "--out", str(tmp_path / "flipped"))
    assert code == 0, output
    assert "gripper: inferred 0 = open, 0.98 = closed from 4 episodes (4 start open; gripper column gripper)" in output
    assert "override with --gripper-open-value / --gripper-closed-value" in output
    code, output = _run("--input", str(canonical), "--out", str(tmp_path / "canonical"))
    assert code == 0, output
    assert "inferred 1 = open, 0.02 = closed" in output
    # Same demos, opposite polarity: the same grasps, releases and keyframes.
    assert _keyframes(tmp_path / "flipped") == _keyframes(tmp_path / "canonical")
    options = _manifest(tmp_path / "flipped")["options"]
    assert (options["gripper_open_value"], options["gripper_closed_value"]) == (0.0, 0.98)


def test_the_inference_reads_every_listed_episode_whatever_the_subset(flipped_and_canonical, tmp_path: Path) -> None:
    flipped, _ = flipped_and_canonical
    seen = []
    for demos in ("1", "3"):
        code, output = _run("--input", str(flipped), "--out", str(tmp_path / demos), "--demos", demos)
        assert code == 0, output
        assert "from 4 episodes" in output
        options = _manifest(tmp_path / demos)["options"]
        seen.append((options["gripper_open_value"], options["gripper_closed_value"]))
    assert seen[0] == seen[1]


def test_the_flags_override_the_inference(flipped_and_canonical, tmp_path: Path) -> None:
    flipped, _ = flipped_and_canonical
    code, output = _run("--input", str(flipped), "--out", str(tmp_path / "wrong"),
                        "--gripper-open-value", "1", "--gripper-closed-value", "0")
    assert "inferred" not in output
    assert code == 3 and "reads closed for the whole episode" in output  # the user's polarity is taken at its word
    code, output = _run("--input", str(flipped), "--out", str(tmp_path / "contradicts"), "--gripper-closed-value", "0")
    assert code == 2 and "--gripper-closed-value 0 contradicts the data" in output
    assert not (tmp_path / "contradicts").exists()


def test_an_ambiguous_set_is_a_usage_error_naming_the_flags(tmp_path: Path) -> None:
    src = synthetic.write_lerobot_v30(tmp_path / "mixed", _episodes(range(50, 54), flip={1, 3}), camera_kind=None)
    out = tmp_path / "out"
    code, output = _run("--input", str(src), "--out", str(out))
    assert code == 2, output
    assert f"{src}: cannot tell which gripper reading is open from 4 episodes: 2 start at their highest reading, 2 at their lowest" in output
    assert "pass --gripper-open-value / --gripper-closed-value" in output
    assert not out.exists()


def test_a_minority_that_starts_closed_is_outvoted_and_rejected(tmp_path: Path) -> None:
    src = synthetic.write_lerobot_v30(tmp_path / "one_odd", _episodes(range(60, 64), flip={0, 1, 2}), camera_kind=None)
    out = tmp_path / "out"
    code, output = _run("--input", str(src), "--out", str(out))
    assert code == 3, output
    assert "inferred 0 = open" in output and "(3 start open; 1 start closed;" in output
    assert _manifest(out)["counts"]["annotated"] == 3


def test_an_850_open_logger_needs_no_gripper_values(tmp_path: Path) -> None:
    ep = synthetic.synthesize(61, synthetic.TASKS[2], image_size=None)
    lab = tmp_path / "lab"
    lab.mkdir()
    pd.DataFrame({"time": ep.t, "x": ep.pos[:, 0], "y": ep.pos[:, 1], "z": ep.pos[:, 2], "roll": ep.rpy[:, 0],
                  "pitch": ep.rpy[:, 1], "yaw": ep.rpy[:, 2], "gripper_pos": 850 * ep.gripper}).to_csv(lab / "run1.csv", index=False)
    (lab / "episodes.csv").write_text(f"file,task\nrun1.csv,{ep.task}\n")
    code, output = _run("--input", str(lab), "--out", str(tmp_path / "out"), "--gripper", "gripper_pos")
    assert code == 0, output
    assert "inferred 850 = open, " in output and "gripper column gripper_pos" in output


def test_infer_range_is_robust_to_spikes_and_wide_failed_grasps() -> None:
    rng = np.random.default_rng(0)
    holding = np.r_[np.full(50, 0.0), np.linspace(0, 0.6, 20), np.full(100, 0.6), np.linspace(0.6, 0, 20), np.zeros(50)]
    failed = np.r_[np.zeros(40), np.linspace(0, 0.98, 20), np.full(30, 0.98), np.linspace(0.98, 0, 20), holding]
    eps = [EpisodeGripper.of(g + rng.normal(0, 0.002, len(g))) for g in (holding, failed, holding)]
    spiky = holding.copy()
    spiky[100] = 40.0  # one reading off the scale does not move the range
    eps.append(EpisodeGripper.of(spiky))
    found = infer_range(eps)
    assert abs(found.open_value) < 0.01 and 0.97 < found.closed_value < 0.99
    assert (found.agree, found.disagree, found.undecided) == (4, 0, 0)
    with pytest.raises(AmbiguousGripper, match="undecided"):
        infer_range([EpisodeGripper.of(np.full(100, 0.5))])  # never moves
