"""The LIBERO demo-file reader and writer: both variants, and refusal of broken files."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from annotate.episode import EpisodeError
from annotate.formats import libero_hdf5 as hdf5
from annotate.sources.libero.orientation import Orientation, orient_boxes, orient_images, orient_points

T, S, H = 6, 92, 8


def _record(seed: int = 0, t: int = T) -> hdf5.DemoRecord:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (t, H, H, 3), dtype=np.uint8)
    return hdf5.DemoRecord(
        actions=rng.uniform(-1, 1, (t, 7)), states=rng.normal(size=(t, S)), robot_states=rng.normal(size=(t, 9)),
        ee_pos=rng.normal(size=(t, 3)), ee_ori=rng.normal(size=(t, 3)), gripper_states=rng.normal(size=(t, 2)),
        joint_states=rng.normal(size=(t, 7)), agentview=img, wrist=img[:, ::-1].copy(),
        rewards=np.eye(t)[-1], dones=np.eye(t)[-1], model_file="<mujoco/>", init_state=rng.normal(size=S),
    )


def test_original_variant_round_trip(tmp_path: Path):
    path = tmp_path / "task_demo.hdf5"
    recs = [_record(0), _record(1, t=4)]
    hdf5.write_file(path, recs, hdf5.ORIGINAL, {"problem_info": json.dumps({"language_instruction": "do it"}),
                                                "bddl_file_name": "x.bddl"})
    listing = hdf5.open_file(path)
    assert listing.variant == hdf5.ORIGINAL and listing.demos == ["demo_0", "demo_1"]
    assert listing.lengths == {"demo_0": T, "demo_1": 4} and listing.image_size == H
    assert listing.attrs["num_demos"] == 2 and listing.attrs["total"] == T + 4
    assert hdf5.problem_info(listing.attrs)["language_instruction"] == "do it"
    demo = hdf5.read_demo(path, "demo_0")
    np.testing.assert_array_equal(demo.actions, recs[0].actions)
    np.testing.assert_array_equal(demo.states, recs[0].states)
    np.testing.assert_array_equal(demo.agentview, recs[0].agentview)
    np.testing.assert_array_equal(demo.wrist, recs[0].wrist)
    np.testing.assert_array_equal(demo.gripper_states, recs[0].gripper_states)
    with h5py.File(path) as f:
        assert f["data/demo_0/obs/agentview_rgb"].compression == "gzip"
        assert f["data/demo_0"].attrs["model_file"] == "<mujoco/>"
        assert f["data/demo_1"].attrs["num_samples"] == 4


def test_openvla_variant_has_no_attrs_and_demos_sort_naturally(tmp_path: Path):
    path = tmp_path / "task_demo.hdf5"
    hdf5.write_file(path, [_record(i) for i in range(11)], hdf5.OPENVLA)
    listing = hdf5.open_file(path)
    assert listing.variant == hdf5.OPENVLA and listing.attrs == {}
    assert listing.demos[:3] == ["demo_0", "demo_1", "demo_2"] and listing.demos[-1] == "demo_10"
    with h5py.File(path) as f:
        assert "model_file" not in f["data/demo_0"].attrs


def _break(path: Path, edit) -> None:
    hdf5.write_file(path, [_record()], hdf5.OPENVLA)
    with h5py.File(path, "a") as f:
        edit(f["data/demo_0"])


@pytest.mark.parametrize("edit, message", [
    (lambda g: g.__delitem__("states"), "missing states"),
    (lambda g: g.__delitem__("obs/agentview_rgb"), "use --images none"),
    (lambda g: (g.__delitem__("actions"), g.create_dataset("actions", data=np.zeros((T - 1, 7)))), "different lengths"),
    (lambda g: (g.__delitem__("actions"), g.create_dataset("actions", data=np.zeros((T, 6)))), r"expected \(T, 7\)"),
    (lambda g: g["states"].__setitem__((2, 3), np.nan), "non-finite values"),
    (lambda g: (g["obs"].__delitem__("ee_pos"), g["obs"].create_dataset("ee_pos", data=np.zeros((T, 2)))), r"expected \(T, 3\)"),
])
def test_broken_demos_are_refused_naming_the_file(tmp_path: Path, edit, message):
    path = tmp_path / "bad_demo.hdf5"
    _break(path, edit)
    with pytest.raises(EpisodeError, match=message) as err:
        hdf5.read_demo(path, "demo_0")
    assert err.value.file == str(path)


def test_files_that_are_not_demo_files_are_refused(tmp_path: Path):
    junk = tmp_path / "junk.hdf5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(EpisodeError, match="not a readable HDF5"):
        hdf5.open_file(junk)
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("data")
    with pytest.raises(EpisodeError, match="no data/demo_"):
        hdf5.open_file(empty)
    with pytest.raises(EpisodeError, match="no group data/demo_7"):
        hdf5.write_file(empty, [_record()], hdf5.OPENVLA)
        hdf5.read_demo(empty, "demo_7")


def test_orientations_move_pixels_with_the_image():
    rng = np.random.default_rng(3)
    size = 7
    raw = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
    box = np.array([1, 2, 3, 5])
    mask = np.zeros((size, size, 1), dtype=np.uint8)
    mask[box[1]:box[3] + 1, box[0]:box[2] + 1] = 1
    for o in Orientation:
        img = orient_images(raw, o)
        m = orient_images(mask, o)[..., 0]
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        assert orient_boxes(box, size, o).tolist() == [cols[0], rows[0], cols[-1], rows[-1]]
        u, v = orient_points(np.array([4, 1]), size, o).tolist()
        np.testing.assert_array_equal(img[v, u], raw[1, 4])
    np.testing.assert_array_equal(orient_images(raw, Orientation.openvla), raw[::-1, ::-1])
