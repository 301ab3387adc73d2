"""ClevrSkills-style demo generation on ManiSkill3 / SAPIEN: physics, trace, layout, read-back.

These run the real simulator (CPU PhysX, software Vulkan): a few short state-only episodes, one
rendered at a small resolution, and one two-process run. They check what the generator
promises: success judged by the physics, a suction cup that holds and lets go, ClevrSkills'
solver states, files the annotation reads back without special cases (with the oracle's own
subtask boundaries recovered exactly), and the same bytes for the same seed.
"""

from __future__ import annotations

import bz2
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from annotate.sim.maniskill.tasks import area_points, sample_plan
from annotate.formats import clevrskills as native
from annotate.sources.clevrskills import source
from annotate.sources.clevrskills.oracle import oracle_segments

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env() -> Any:
    from annotate.sim.generate import _init_worker, _WORKER, GenerateOptions

    _init_worker(GenerateOptions(images=False))
    return _WORKER["env"]


@pytest.fixture(scope="module")
def next_to(env: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    from annotate.sim.maniskill.episode import EpisodeConfig, run_episode

    plan = sample_plan("place-next-to", 2, 0)
    out = run_episode(env, plan, EpisodeConfig(images=False))
    assert out.success, out.reason
    root = tmp_path_factory.mktemp("demos")
    native.write_episode(root / plan.folder / "traj_0", out.episode)
    return out, root


def test_demo_succeeds_by_the_physics(next_to: tuple[Any, Path]) -> None:
    out, root = next_to
    ep = native.read_episode(root / out.plan.folder / "traj_0")
    assert ep.success[-3:].all() and not ep.success[0]
    a, b = out.plan.goals[0]
    actors = np.load(root / out.plan.folder / "traj_0" / "extra" / "actors.npy")
    assert actors.shape == (ep.num_steps + 1, 13 * 2)
    final_a, final_b = actors[-1, 13 * a:13 * a + 3], actors[-1, 13 * b:13 * b + 3]
    area = area_points(final_b[:2], out.plan.side)
    assert np.min(np.linalg.norm(area - final_a[:2], axis=1)) < 0.02, "the object rests beside, on the named side"
    assert abs(final_a[2] - actors[0, 13 * a + 2]) < 0.002, "back on the table, upright"
    assert out.placement_error_cm[0] < 1.0
    assert ep.ee_pose.shape == (ep.num_steps + 1, 7) and np.allclose(np.linalg.norm(ep.ee_pose[:, 3:], axis=1), 1, atol=1e-4)
    assert np.all(np.abs(ep.actions) <= 1.0 + 1e-9)


def test_suction_holds_rigidly_then_lets_go(next_to: tuple[Any, Path]) -> None:
    out, root = next_to
    ep = native.read_episode(root / out.plan.folder / "traj_0")
    held = ep.vacuum_grasping
    rows = np.flatnonzero(held)
    assert len(rows) > 10 and np.all(np.diff(rows) == 1), "one grasp, held without dropping"
    assert ep.vacuum_on[rows].all() and not ep.vacuum_on[rows[-1] + 1], "held only while suction is on"
    assert ep.vacuum_ready[rows[0] - 1:rows[0] + 1].any(), "suction grips when the tip touches the top"
    a = out.plan.goals[0][0]
    actors = np.load(root / out.plan.folder / "traj_0" / "extra" / "actors.npy")
    offset = actors[rows, 13 * a:13 * a + 3] - ep.ee_pose[rows, :3]
    assert np.ptp(offset, axis=0).max() < 0.003, "the held object moves with the tool tip"
    lifted = actors[rows, 13 * a + 2].max() - actors[0, 13 * a + 2]
    assert lifted > 0.02
    after = actors[rows[-1] + 3:, 13 * a:13 * a + 3]
    assert np.ptp(after, axis=0).max() < 0.01, "released, it stays where it was put"


def test_trace_has_clevrskills_solver_states(next_to: tuple[Any, Path]) -> None:
    out, root = next_to
    folder = root / out.plan.folder / "traj_0"
    trace = native.read_trace(folder / native.TRACE, out.steps)
    info = json.loads((folder / "info.json").read_text())
    names = set(info["textures"])
    assert len(names) == out.plan.num_objects
    seen: list[str] = []
    for levels in trace:
        emitted = [s["action_emitted"] for s in levels]
        assert sum(emitted) == 1 and emitted[-1], "exactly one level, the deepest, emits the action"
        assert levels[0]["solver_class"] == "Solver" and levels[0]["prompts"] == info["prompts"]
        for s in levels:
            assert {"solver_class", "solver_python_id", "solver_random_id", "action_emitted"} <= set(s)
        if len(levels) > 1:
            pmp = levels[1]
            assert pmp["solver_class"] == "PickMove3dPlaceSolver"
            assert f"{pmp['actor'][0]}_{pmp['actor'][1]}" in names
            assert pmp["area_description"] == out.plan.side and f"{pmp['area_actor'][0]}_{pmp['area_actor'][1]}" in names
            assert pmp["target_pose_name"] == f"area {out.plan.side} {pmp['area_actor'][0]}"
            assert pmp["feasible_positions"].shape[1] == 3 and pmp["match_ori"] is False and pmp["lift"] == 0.03
        leaf = levels[-1]
        if not seen or seen[-1] != leaf["solver_class"]:
            seen.append(leaf["solver_class"])
        if leaf["solver_class"] == "Move3dSolver":
            assert isinstance(leaf["target_pose"], tuple) and len(leaf["target_pose"][0]) == 3 and len(leaf["target_pose"][1]) == 4
            assert leaf["vacuum"] == bool(leaf["grasped_actors"]) or leaf["vacuum"]
        if leaf["solver_class"] == "PlaceSolver":
            assert {"actor", "target_pose", "target_pose_name", "match_ori_2d", "drop_distance"} <= set(leaf)
    assert seen[:4] == ["Move3dSolver", "PickSolver", "Move3dSolver", "PlaceSolver"] or seen[:3] == ["PickSolver", "Move3dSolver", "PlaceSolver"]
    first_move = next(lv[-1] for lv in trace if lv[-1]["solver_class"] == "Move3dSolver")
    assert first_move["target_pose_name"].startswith("{obj:") and first_move["vacuum"] is False
    # ClevrSkills pickles this dict with np.save. The annotate reader never opens it, and the
    # restricted unpickler refuses object arrays; this file was written by our generator a moment
    # ago in this test, so plain np.load is safe here.
    labels = np.load(folder / "action_labels.npy", allow_pickle=True).item()
    assert sorted(labels) == list(range(1, out.steps + 1))
    assert all(set(v) == {"mid_act_label", "low_act_label"} for v in labels.values())


def test_annotation_recovers_the_oracles_subtasks(next_to: tuple[Any, Path]) -> None:
    out, root = next_to
    refs, rejects = source.list_episodes(root)
    assert not rejects and len(refs) == 1
    ref = refs[0]
    assert ref.group == "place-next-to" and ref.num_objects == 2
    ann = source.annotate_episode(ref, source.ClevrSkillsOptions(images="none"))
    got = [(s.start, s.stop, s.label) for s in ann.segments]
    assert got == out.solver_runs, "segment boundaries from the written trace equal the oracle's own record"
    texts = [s.text for s in ann.segments]
    mover = out.plan.objects[out.plan.goals[0][0]].name
    other = out.plan.objects[out.plan.goals[0][1]].name
    assert f"pick up the {mover}" in texts
    assert f"carry the {mover} to the area {out.plan.side} the {other}" in texts
    assert f"place the {mover} {out.plan.side} the {other}" in texts
    assert oracle_segments(native.read_episode(ref.path).trace)[-1].kind == "done"


def test_same_seed_gives_the_same_bytes(env: Any, next_to: tuple[Any, Path], tmp_path: Path) -> None:
    from annotate.sim.maniskill.episode import EpisodeConfig, run_episode

    first, root = next_to  # generated before other episodes ran in this process
    run_episode(env, sample_plan("stack-tower", 2, 5), EpisodeConfig(images=False, max_steps=40))
    again = run_episode(env, sample_plan("place-next-to", 2, 0), EpisodeConfig(images=False))
    native.write_episode(tmp_path / "traj_0", again.episode)
    old = root / first.plan.folder / "traj_0"
    for rel in ("actions.npy", "agent/ee_pose.npy", "extra/actors.npy", "env_states.npy", "info.json", "ep_info.json"):
        assert (old / rel).read_bytes() == (tmp_path / "traj_0" / rel).read_bytes(), rel
    assert bz2.decompress((old / native.TRACE).read_bytes()) == bz2.decompress((tmp_path / "traj_0" / native.TRACE).read_bytes())


def test_failed_seeds_are_counted_and_never_written(tmp_path: Path) -> None:
    from cli import app

    out = tmp_path / "fails"
    res = CliRunner().invoke(app, ["clevrskills", "generate", "--task", "stack-tower", "--objects", "2", "--demos", "1",
                                   "--no-images", "--max-steps", "3", "--workers", "1", "--quiet", "--out", str(out)],
                             terminal_width=200)
    assert res.exit_code == 3, res.output
    assert not list(out.rglob("traj_*")), "a failed episode is never written as a demo"
    report = json.loads((out / "single_stack_2obj" / "generate.json").read_text())
    assert report["complete"] and report["written"] == 0 and report["failures"] == report["attempts"] == 13
    assert all("not solved within 3 steps" in f["reason"] for f in report["failed_seeds"])


def test_rendered_demo_end_to_end(tmp_path: Path) -> None:
    """Base + hand camera mp4 and camera parameters, annotated back with images, then validated."""
    from annotate.sim.generate import Cell, GenerateOptions, _WORKER, run_generate
    from annotate.video import decode_frames
    from cli import app

    saved = dict(_WORKER)  # run_generate builds its own (rendering) simulator in this process
    try:
        summary = run_generate([Cell("place-on-top", 2, 1)], tmp_path / "demos", GenerateOptions(seed=3, image_size=64))
    finally:
        _WORKER.update(saved)
    assert summary.complete and summary.written == 1 and summary.images
    folder = next((tmp_path / "demos").rglob("traj_*"))
    assert folder.parent.name == "place_on_top_2obj" and folder.name == "traj_3"
    t = int(np.load(folder / "actions.npy").shape[0])
    for cam in ("base_camera", "hand_camera"):
        frames = list(decode_frames(folder / "image" / cam / "rgb.mp4"))
        assert len(frames) == t + 1 and frames[0].shape == (64, 64, 3)
        assert float(np.std(frames[0])) > 5, "a real picture, not a blank frame"
        k = np.load(folder / "camera_param" / cam / "intrinsic_cv.npy")
        ext = np.load(folder / "camera_param" / cam / "extrinsic_cv.npy")
        assert k.shape == (t + 1, 3, 3) and ext.shape == (t + 1, 3, 4)
        boxes = sorted((folder / "extra" / "actor_mesh_bbox" / cam).glob("*.npy"))
        assert len(boxes) == 2
        for box in map(np.load, boxes):
            assert box.shape == (t + 1, 2, 3) and np.all(box[:, 0, :2] <= box[:, 1, :2]) and box[..., :2].max() <= 63
    base = list(decode_frames(folder / "image" / "base_camera" / "rgb.mp4"))
    assert np.abs(base[0].astype(int) - base[t // 2].astype(int)).mean() > 0.5, "the robot moves in the video"
    runner = CliRunner()
    res = runner.invoke(app, ["clevrskills", "--input", str(tmp_path / "demos"), "--out", str(tmp_path / "ann"),
                              "--image-size", "64", "--workers", "1", "--quiet"], terminal_width=200)
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["validate", str(tmp_path / "ann")]).exit_code == 0


def test_workers_do_not_change_the_demos(env: Any, tmp_path: Path) -> None:
    from annotate.sim.generate import Cell, GenerateOptions, _WORKER, run_generate

    cells = [Cell("place-on-top", 2, 1), Cell("place-next-to", 2, 1)]
    options = GenerateOptions(seed=20, images=False)
    saved = dict(_WORKER)
    try:
        one = run_generate(cells, tmp_path / "w1", options, workers=1)
    finally:
        _WORKER.update(saved)
    two = run_generate(cells, tmp_path / "w2", options, workers=2)
    assert one.written == two.written == 2
    files = sorted(p.relative_to(tmp_path / "w1") for p in (tmp_path / "w1").rglob("*") if p.is_file() and p.name != "generate.json")
    assert files and files == sorted(p.relative_to(tmp_path / "w2") for p in (tmp_path / "w2").rglob("*") if p.is_file() and p.name != "generate.json")
    for rel in files:
        assert (tmp_path / "w1" / rel).read_bytes() == (tmp_path / "w2" / rel).read_bytes(), rel
