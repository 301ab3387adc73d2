"""LIBERO in the simulator, on the bundled sample (the original release's layout: frames after
each action, first 5 steps dropped): replay labels against the truth recorded at generation, the
CLI end to end with bad episodes beside a good one, and the generator's OpenVLA variant (frames
before each action). One scene (LIBERO-Spatial task 0) is built once for the whole module: every test uses
that task, and the per-process scene cache makes the pipeline and the generator reuse it."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image
from typer.testing import CliRunner

from annotate.resources import resource_dir
from annotate.formats import libero_hdf5 as hdf5
from annotate.sources.libero import source
from annotate.sources.libero.alignment import OBS_AFTER_ACTION, OBS_BEFORE_ACTION
from annotate.sources.libero.orientation import Orientation, orient_boxes

pytestmark = pytest.mark.sim

TASK = "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
SAMPLE = resource_dir("data_samples") / "libero" / "libero_spatial" / f"{TASK}_demo.hdf5"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]) + 1)
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]) + 1)
    area = lambda x: (x[2] - x[0] + 1) * (x[3] - x[1] + 1)  # noqa: E731
    return ix * iy / (area(a) + area(b) - ix * iy)


def _truth(path: Path) -> dict:
    return json.loads(path.with_name(path.name.replace(".hdf5", ".phases.json")).read_text())


def _check_against_truth(ep, truth: dict, size: int, max_start_error: int = 3) -> None:
    o = Orientation.openvla
    boxes = orient_boxes(np.array(truth["truth"]["boxes"]), size, o)
    visible = np.array(truth["truth"]["visible"], dtype=bool)
    names = truth["truth"]["objects"]
    ious = []
    for t, row in enumerate(map(json.loads, ep.columns["visible_objects_json"])):
        got = {b["name"]: b["bbox"] for b in row}
        for k, name in enumerate(names):
            if visible[t, k]:
                assert name in got, (t, name)
                ious.append(_iou(np.array(got[name]), boxes[t, k]))
    assert np.mean(ious) >= 0.95
    rs = np.array(truth["truth"]["gripper_pixel_robosuite"])  # upright (row, col)
    want = np.stack([size - 1 - rs[:, 1], rs[:, 0]], axis=1)  # openvla [u, v]
    assert np.abs(np.asarray(ep.columns["gripper_pixel"]) - want).max() <= 1
    planned = [s.start for s in ep.segments]
    scripted = [s["start"] for s in truth["subtasks"]]
    assert [s.text for s in ep.segments] == [s["text"] for s in truth["subtasks"]]
    assert np.abs(np.array(planned) - scripted).max() <= max_start_error, (planned, scripted)


@pytest.fixture(scope="module")
def sample_episode():
    refs, rejects, facts = source.list_episodes(SAMPLE.parent)
    assert not rejects and facts["image_sizes"] == {"128": 1} and len(refs) == 1
    options = source.LiberoOptions(image_size=128)
    return refs[0], options, source.annotate_episode(refs[0], options)


def test_sample_labels_match_the_simulator_truth(sample_episode):
    ref, options, ep = sample_episode
    doc = _truth(SAMPLE)
    truth = doc["demos"]["demo_0"]
    assert doc["variant"] == hdf5.ORIGINAL and truth["truth"]["frames_show"] == OBS_AFTER_ACTION
    assert ep.episode["libero_alignment"] == OBS_AFTER_ACTION  # measured, not taken from the phases file
    _check_against_truth(ep, truth, 128)
    c = ep.columns
    t = ep.length
    assert t == truth["length"] == truth["rollout_steps"] - 5 == 116  # LIBERO's cap_index drops 5 steps
    # The CoT carries each part in the paper's order, equal to its own column.
    for i in (0, 40, t - 1):
        lines = c["thought"][i].splitlines()
        assert [ln.split(":")[0] for ln in lines] == ["PLAN", "VISIBLE OBJECTS", "SUBTASK REASONING", "SUBTASK", "MOVE", "GRIPPER POSITION"]
        assert lines[0] == f"PLAN: {c['plan'][i]}" and lines[3] == f"SUBTASK: {c['subtask'][i]}"
        assert lines[4] == f"MOVE: {c['motion_primitive'][i]}"
        assert lines[5] == f"GRIPPER POSITION: [{c['gripper_pixel'][i][0]}, {c['gripper_pixel'][i][1]}]"
        assert all(f"{b['name']}: [{','.join(map(str, b['bbox']))}]" in lines[1] for b in json.loads(c["visible_objects_json"][i]))
    # The grasp happens at the bowl; the frames are stored raw and written raw[::-1, ::-1].
    pick = next(s for s in ep.segments if s.kind == "pick")
    assert c["nearest_object"][pick.stop - 1] == "akita_black_bowl_1"
    assert any("close gripper" in m for m in c["motion_primitive"][pick.start:pick.stop])
    # One word for a still hand in both columns of a row (--close-cm): `move` "stop" exactly where MOVE has no "move ...".
    assert "close" not in set(c["move"]) and "stop" in set(c["move"])
    assert all((mv == "stop") == (not m.startswith("move ")) for mv, m in zip(c["move"], c["motion_primitive"]))
    raw = hdf5.read_demo(SAMPLE, "demo_0").agentview[10]
    jpeg = np.asarray(Image.open(io.BytesIO(c["observation.images.base"][10])), dtype=np.int16)
    assert np.abs(jpeg - raw[::-1, ::-1]).mean() < 6 < np.abs(jpeg - raw).mean()
    from annotate.sim.libero.scene import cached_scenes

    again = source.annotate_episode(ref, options)
    assert cached_scenes() == 1  # the second episode of the task reused the scene
    assert list(again.columns["thought"]) == list(c["thought"])  # replay is deterministic
    np.testing.assert_array_equal(again.columns["object_positions"], c["object_positions"])  # the stepped last state too


def _copy(src: Path, dst: Path, edit=None) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    if edit is not None:
        with h5py.File(dst, "a") as f:
            edit(f)
    return dst


def _narrow_states(f: h5py.File) -> None:
    g = f["data/demo_0"]
    states = g["states"][()]
    del g["states"]
    g.create_dataset("states", data=states[:, :-3])


def _scramble_arm(f: h5py.File) -> None:
    """States that fit the model's size but not the recorded motion (as states of another
    task or model would): the arm's joints replayed backwards, so obs/ee_pos disagrees."""
    g = f["data/demo_0"]
    states = g["states"][()]
    states[:, 1:10] = states[::-1, 1:10]
    del g["states"]
    g.create_dataset("states", data=states)


def test_cli_annotates_the_good_and_rejects_the_bad(tmp_path: Path, sample_episode):
    from cli import app
    from annotate.shards.validate import validate_dataset

    inp = tmp_path / "in" / "libero_spatial"
    _copy(SAMPLE, inp / SAMPLE.name)
    _copy(SAMPLE, inp / "narrow" / SAMPLE.name, _narrow_states)
    _copy(SAMPLE, inp / "scrambled" / SAMPLE.name, _scramble_arm)
    _copy(SAMPLE, inp / "no_ee" / SAMPLE.name, lambda f: f["data/demo_0/obs"].__delitem__("ee_pos"))

    def no_attrs(f: h5py.File) -> None:
        for k in list(f["data"].attrs):
            del f["data"].attrs[k]

    _copy(SAMPLE, inp / "unknown" / "stack_the_moon_on_the_plate_demo.hdf5", no_attrs)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["libero", "--input", str(inp.parent), "--out", str(out), "--workers", "1", "--quiet"])
    assert result.exit_code == 3, result.output
    manifest = json.loads((out / "meta" / "manifest.json").read_text())
    reasons = {Path(r["file"]).parent.name: r["reason"] for r in manifest["rejects"]}
    assert "do not fit" in reasons["narrow"] and "1 + nq" in reasons["narrow"]
    assert "fits neither layout" in reasons["scrambled"]
    assert "cm from the states before each action" in reasons["scrambled"]
    assert "cm from the states after it" in reasons["scrambled"]
    assert "no obs/ee_pos" in reasons["no_ee"]
    assert "unknown task 'stack_the_moon_on_the_plate'" in reasons["unknown"]
    assert manifest["counts"]["annotated"] == 1 and manifest["counts"]["rejected"] == 4
    assert manifest["episode_counts"] == {"libero_alignment": {OBS_AFTER_ACTION: 1}}
    assert validate_dataset(out) == []
    table = pq.read_table(next((out / "data").rglob("*.parquet")))
    assert table.num_rows == 116
    episodes = pq.read_table(next((out / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    assert [e["hyt/libero_alignment"] for e in episodes] == [OBS_AFTER_ACTION]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert str(table.schema.field("visible_objects_json").type) == "string"
    assert info["features"]["object_boxes"]["shape"] == [len(info["features"]["object_boxes"]["names"]), 4]
    assert info["features"]["observation.images.base"]["shape"] == [128, 128, 3]
    assert info["features"]["observation.images.wrist"]["shape"] == [128, 128, 3]
    assert info["robot_type"] == "panda" and info["fps"] == 20


def test_generated_openvla_variant_annotates_like_its_script(tmp_path: Path, sample_episode):
    from annotate.sim.libero.generate import GenerateOptions, generate

    report = generate(GenerateOptions(suite="libero_spatial", task=0, demos=1, out=tmp_path, variant=hdf5.OPENVLA,
                                      first_init=2, max_attempts=2))
    assert report.kept == 1 and report.file.name == f"{TASK}_demo.hdf5"
    listing = hdf5.open_file(report.file)
    assert listing.variant == hdf5.OPENVLA and listing.attrs == {} and listing.image_size == 256
    demo = hdf5.read_demo(report.file, "demo_0")
    a = demo.actions
    noop = (np.linalg.norm(a[1:, :6], axis=1) < 1e-4) & (a[1:, 6] == a[:-1, 6])
    assert not noop.any()  # OpenVLA's regeneration drops no-op steps
    truth = _truth(report.file)["demos"]["demo_0"]
    assert truth["length"] == demo.num_steps < truth["rollout_steps"]
    refs, rejects, _ = source.list_episodes(tmp_path)  # task from the file name: no attrs
    assert not rejects
    ep = source.annotate_episode(refs[0], source.LiberoOptions(images="none", image_size=256))
    assert truth["truth"]["frames_show"] == ep.episode["libero_alignment"] == OBS_BEFORE_ACTION
    _check_against_truth(ep, truth, 256)
