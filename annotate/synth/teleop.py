"""Human-like 60 Hz teleop pick-and-place demonstrations, with their ground truth.

Why a generator: real xArm teleop recordings are not shippable, and the labeller must be checked
against known grasp / release times and keyframes. The trajectories carry what makes real teleop
data hard: minimum-jerk reaches that curve like a hand does, physiological tremor (8-12 Hz,
sub-millimetre) and a slow wander, hesitations with tremor, exact no-motion stretches (the
operator lets go of the clutch and the arm holds its pose to the bit), a top-down gripper whose
roll sits at +-pi (so recorded angles wrap constantly), a gripper reading with sensor noise that
ramps closed to the object's width, optional failed grasps (close on nothing, open, shift,
retry), clock jitter, and optional defects for the rejection tests.

It writes the layouts the source reads: LeRobot v3.0 and v2.1 (pyarrow, as lerobot lays them
out; cameras as mp4 or as PNG bytes in the rows) and plain recordings (CSV / Parquet + an
episodes file + an mp4 per episode). Ground truth per episode: grasp and release times (the
moment the noise-free gripper crosses halfway between its levels), the keyframe times computed
from the noise-free positions, the number of attempts.

    python -m annotate.synth.teleop --out data_samples/teleop   # the bundled samples
"""

from __future__ import annotations

import argparse
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from annotate.shards.schema import hf_feature
from annotate.rotations import rpy_to_quat, wrap_angle
from annotate.video import write_mp4

FPS = 60.0
HOME = np.array([0.30, 0.0, 0.25])
GRASP_Z, HOVER_Z, CARRY_Z = 0.03, 0.12, 0.15
TASKS: tuple[tuple[str, str, str], ...] = (
    ("banana", "in", "green bowl"),
    ("red cube", "in", "brown bag"),
    ("tomato", "left of", "lettuce"),
    ("zucchini", "in front of", "green cube"),
)
COLOURS = {"banana": (230, 200, 40), "green bowl": (40, 160, 70), "red cube": (200, 40, 40), "brown bag": (130, 90, 50),
           "tomato": (220, 60, 40), "lettuce": (120, 200, 90), "zucchini": (40, 110, 40), "green cube": (60, 200, 60)}
# Where the place pose sits relative to obj2 (base frame: +x forward, +y left), and its height.
PLACE_OFFSETS = {"in": (0.0, 0.0, 0.07), "on": (0.0, 0.0, 0.08), "left of": (0.0, 0.09, 0.04),
                 "right of": (0.0, -0.09, 0.04), "in front of": (-0.09, 0.0, 0.04), "behind": (0.09, 0.0, 0.04),
                 "next to": (0.0, 0.09, 0.04)}
DEFECTS = ("no_grasp", "no_release", "release_before_grasp", "nan", "non_monotonic", "bad_instruction")
STATE_NAMES_QUAT = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]
CAMERA = "observation.images.front"
WRIST = "observation.images.wrist"  # optional second camera, always PNG bytes in the rows


@dataclass
class SyntheticEpisode:
    task: str
    t: np.ndarray  # (N,) seconds from the start, with clock jitter
    pos: np.ndarray  # (N, 3) metres, robot base frame
    rpy: np.ndarray  # (N, 3) radians, wrapped to [-pi, pi)
    gripper: np.ndarray  # (N,) opening, 1 = open, 0 = closed
    command: np.ndarray  # (N, 8) the operator's commanded pose + gripper (LeRobot "action")
    frames: np.ndarray | None  # (N, H, W, 3) uint8 top-down view
    truth: dict[str, Any] = field(default_factory=dict)


class _Timeline:
    """Piecewise trajectory built phase by phase at the recording rate."""

    def __init__(self, rng: np.random.Generator, fps: float) -> None:
        self.rng, self.fps = rng, fps
        self.pos: list[np.ndarray] = []
        self.yaw: list[np.ndarray] = []
        self.grip: list[np.ndarray] = []
        self.exact: list[np.ndarray] = []  # True where the arm holds its pose exactly
        self.tremor_on: list[np.ndarray] = []
        self.p, self.y, self.g = HOME.copy(), 0.0, 1.0
        self.events: dict[str, float] = {}

    @property
    def n(self) -> int:
        return sum(len(a) for a in self.pos)

    def _steps(self, seconds: float) -> int:
        return max(1, int(round(seconds * self.fps)))

    def move(self, target: np.ndarray, seconds: float, yaw: float | None = None, curve: float = 0.015) -> None:
        k = self._steps(seconds)
        tau = np.arange(1, k + 1) / k
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5  # minimum jerk
        start, delta = self.p.copy(), np.asarray(target, dtype=np.float64) - self.p
        # A hand's reach bows sideways: a bump perpendicular to the motion, zero at both ends.
        side = np.cross(delta, [0.0, 0.0, 1.0])
        norm = np.linalg.norm(side)
        bump = (side / norm if norm > 1e-9 else np.zeros(3)) * self.rng.uniform(-curve, curve)
        path = start + s[:, None] * delta + np.sin(np.pi * s)[:, None] * bump
        y_end = self.y if yaw is None else yaw
        self._append(path, self.y + s * (y_end - self.y), np.full(k, self.g), exact=False)
        self.p, self.y = np.asarray(target, dtype=np.float64).copy(), y_end

    def hold(self, seconds: float, exact: bool) -> None:
        k = self._steps(seconds)
        self._append(np.repeat(self.p[None], k, axis=0), np.full(k, self.y), np.full(k, self.g), exact=exact)

    def gripper(self, level: float, seconds: float, event: str | None = None) -> None:
        """Ramp the gripper (smoothstep) with the arm still; record when it crosses halfway."""
        k = self._steps(seconds)
        tau = np.arange(1, k + 1) / k
        s = tau * tau * (3 - 2 * tau)
        start = self.g
        if event is not None:
            # Halfway between the levels: s = 0.5 at tau = 0.5 for a smoothstep.
            self.events[event] = (self.n + 0.5 * k) / self.fps
        self._append(np.repeat(self.p[None], k, axis=0), np.full(k, self.y), start + s * (level - start), exact=False)
        self.g = level

    def _append(self, pos: np.ndarray, yaw: np.ndarray, grip: np.ndarray, exact: bool) -> None:
        self.pos.append(pos)
        self.yaw.append(yaw)
        self.grip.append(grip)
        self.exact.append(np.full(len(pos), exact))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (np.concatenate(self.pos), np.concatenate(self.yaw), np.concatenate(self.grip), np.concatenate(self.exact))


def _place_pose(obj2_xy: np.ndarray, position: str) -> np.ndarray:
    dx, dy, z = PLACE_OFFSETS.get(position, (0.0, 0.09, 0.04))
    return np.array([obj2_xy[0] + dx, obj2_xy[1] + dy, z])


def synthesize(seed: int, task: tuple[str, str, str] | None = None, failed_attempts: int = 0,
               defect: str | None = None, fps: float = FPS, image_size: int | None = 64,
               jitter_s: float = 0.0) -> SyntheticEpisode:
    """One demonstration. `defect` (one of DEFECTS) breaks it the way real recordings break."""
    if defect is not None and defect not in DEFECTS:
        raise ValueError(f"unknown defect {defect!r}; one of {DEFECTS}")
    rng = np.random.default_rng(seed)
    obj1, position, obj2 = task or TASKS[seed % len(TASKS)]
    obj1_xy = np.array([rng.uniform(0.32, 0.45), rng.uniform(-0.15, -0.02)])
    obj2_xy = np.array([rng.uniform(0.35, 0.50), rng.uniform(0.05, 0.16)])
    hold_level = rng.uniform(0.35, 0.45)  # the object's width stops the fingers
    obj_yaw = rng.uniform(-0.6, 0.6)

    tl = _Timeline(rng, fps)
    tl.hold(rng.uniform(0.8, 1.4), exact=True)
    grasp_xy = obj1_xy.copy()
    tl.move([*obj1_xy, HOVER_Z], rng.uniform(1.6, 2.2), yaw=obj_yaw, curve=0.03)
    tl.hold(rng.uniform(0.3, 0.6), exact=False)  # hesitate, hand hovering
    for _ in range(failed_attempts):
        miss = obj1_xy + rng.uniform(0.012, 0.018) * np.array([1.0, 0.0])
        tl.move([*miss, GRASP_Z], rng.uniform(0.9, 1.2), curve=0.004)
        tl.gripper(0.02, 0.5, event=None)  # closes on nothing
        tl.hold(0.3, exact=False)
        tl.gripper(1.0, 0.4)
        tl.move([*miss, GRASP_Z + 0.025], 0.5, curve=0.002)
        tl.move([*grasp_xy, GRASP_Z + 0.025], 0.5, curve=0.002)
    tl.move([*grasp_xy, GRASP_Z], rng.uniform(0.9, 1.2), curve=0.004)
    tl.hold(0.2, exact=False)
    if defect != "no_grasp":
        tl.gripper(hold_level, rng.uniform(0.45, 0.6), event="grasp")
    else:
        tl.hold(0.5, exact=False)
    tl.hold(0.3, exact=False)
    tl.move([*grasp_xy, CARRY_Z], rng.uniform(0.7, 0.9), curve=0.005)
    place = _place_pose(obj2_xy, position)
    mid = 0.5 * (np.array([*grasp_xy, CARRY_Z]) + np.array([place[0], place[1], CARRY_Z]))
    tl.move(mid, rng.uniform(0.8, 1.1), curve=0.02)
    tl.hold(rng.uniform(0.5, 0.9), exact=True)  # the operator re-grips the controller mid-carry
    tl.move([place[0], place[1], CARRY_Z], rng.uniform(0.8, 1.1), curve=0.02)
    tl.hold(rng.uniform(0.2, 0.4), exact=False)
    tl.move(place, rng.uniform(0.8, 1.0), curve=0.004)
    tl.hold(0.2, exact=False)
    if defect != "no_release":
        tl.gripper(1.0, rng.uniform(0.35, 0.45), event="release")
        tl.hold(0.2, exact=False)
        tl.move(place + [0.0, 0.0, 0.10], rng.uniform(0.7, 0.9), curve=0.005)
    tl.hold(rng.uniform(0.6, 1.0), exact=True)

    clean_pos, yaw, clean_grip, exact = tl.arrays()
    n = len(clean_pos)
    t_idx = np.arange(n)
    # Tremor and wander, per axis; held exactly still where the clutch is released.
    f = rng.uniform(8.0, 12.0, size=3)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    tremor = 0.0004 * np.sin(2 * np.pi * f[None] * t_idx[:, None] / fps + phase[None])
    tremor += rng.normal(0.0, 0.00012, size=(n, 3))
    wander = 0.002 * np.sin(2 * np.pi * 0.3 * t_idx[:, None] / fps + rng.uniform(0, 2 * np.pi, size=3)[None])
    pos = clean_pos + tremor + wander
    rpy = np.stack([np.pi + rng.normal(0, 0.003, n) + 0.004 * np.sin(2 * np.pi * f[0] * t_idx / fps),
                    rng.normal(0, 0.003, n), yaw + rng.normal(0, 0.002, n)], axis=1)
    for start, stop in _runs(exact):
        anchor = start - 1 if start > 0 else start
        pos[start:stop] = pos[anchor]
        rpy[start:stop] = rpy[anchor]
    rpy = wrap_angle(rpy)
    grip = np.clip(clean_grip + rng.normal(0.0, 0.006, n), 0.0, 1.02)

    t = t_idx / fps
    if jitter_s > 0:
        t = t + np.clip(rng.normal(0.0, jitter_s, n), -0.4 / fps, 0.4 / fps)
        t[0] = 0.0
    truth = _truth(tl.events, clean_pos, t, failed_attempts, defect)

    holding = np.zeros(n, dtype=bool)
    if "grasp" in tl.events:
        stop = int(round(tl.events.get("release", n / fps) * fps)) if defect != "no_release" else n
        holding[int(round(tl.events["grasp"] * fps)):stop] = True
    frames = _render(pos, grip, obj1_xy, obj2_xy, holding, COLOURS.get(obj1, (200, 60, 60)),
                     COLOURS.get(obj2, (60, 60, 200)), image_size) if image_size else None
    command = np.concatenate([clean_pos, rpy_to_quat(wrap_angle(np.stack([np.full(n, np.pi), np.zeros(n), yaw], 1))),
                              clean_grip[:, None]], axis=1)

    task_text = f"place the {obj1} {position} the {obj2}"
    if defect == "release_before_grasp":
        # The recording starts late, with the object already in the gripper: it is carried and
        # released, never grasped.
        cut = int(round((tl.events["grasp"] + 1.0) * fps))
        t, pos, rpy, grip, clean_grip = t[cut:] - t[cut], pos[cut:], rpy[cut:], grip[cut:], clean_grip[cut:]
        command = command[cut:]
        frames = frames[cut:] if frames is not None else None
    elif defect == "nan":
        pos[n // 2, 1] = np.nan
    elif defect == "non_monotonic":
        k = n // 3
        t[k], t[k + 1] = t[k + 1], t[k]
    elif defect == "bad_instruction":
        task_text = f"wave at the {obj2}"
    truth["task"] = task_text
    return SyntheticEpisode(task_text, t, pos, rpy, grip, command.astype(np.float32), frames, truth)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _truth(events: dict[str, float], clean_pos: np.ndarray, t: np.ndarray, failed: int, defect: str | None,
           keyframe_cm: float = 3.0) -> dict[str, Any]:
    """Event and keyframe times (seconds from the start) from the noise-free trajectory."""
    truth: dict[str, Any] = {"attempts": failed + 1, "defect": defect, "keyframe_cm": keyframe_cm}
    if "grasp" not in events or "release" not in events:
        return truth
    fps_rows = len(t) / max(t[-1], 1e-9)
    g_row = int(round(events["grasp"] * fps_rows))
    r_row = int(round(events["release"] * fps_rows))
    radius = keyframe_cm / 100.0
    near_g = int(np.flatnonzero(np.linalg.norm(clean_pos[: g_row + 1] - clean_pos[g_row], axis=1) <= radius)[0])
    after = np.linalg.norm(clean_pos[g_row: r_row + 1] - clean_pos[r_row], axis=1) <= radius
    near_r = g_row + int(np.flatnonzero(after)[0])
    truth.update({
        "grasp_time_s": round(events["grasp"], 4),
        "release_time_s": round(events["release"], 4),
        "near_grasp_time_s": round(float(t[near_g]), 4),
        "near_release_time_s": round(float(t[near_r]), 4),
    })
    return truth


def _render(pos: np.ndarray, grip: np.ndarray, obj1_xy: np.ndarray, obj2_xy: np.ndarray, holding: np.ndarray,
            c1: tuple[int, int, int], c2: tuple[int, int, int], size: int) -> np.ndarray:
    """A top-down view of the table (x 0.2..0.6 m up the image, y -0.25..0.25 m leftwards)."""
    px = np.linspace(0.25, -0.25, size)  # y across (left of the image = +y)
    py = np.linspace(0.6, 0.2, size)  # x down the image
    gy, gx = np.meshgrid(py, px, indexing="ij")
    frames = np.empty((len(pos), size, size, 3), dtype=np.uint8)
    base = np.full((size, size, 3), 235, dtype=np.uint8)
    obj2_mask = (np.abs(gy - obj2_xy[0]) < 0.04) & (np.abs(gx - obj2_xy[1]) < 0.04)
    base[obj2_mask] = c2
    for i, (p, g) in enumerate(zip(pos, grip)):
        img = base.copy()
        o1 = p[:2] if holding[i] else obj1_xy
        img[(gy - o1[0]) ** 2 + (gx - o1[1]) ** 2 < 0.018**2] = c1
        radius = 0.012 + 0.08 * max(p[2], 0.0)
        ring = np.abs(np.sqrt((gy - p[0]) ** 2 + (gx - p[1]) ** 2) - radius) < 0.004
        img[ring] = (30, 30, 30)
        half = 0.005 + 0.02 * float(np.clip(g, 0, 1))
        for side in (-1, 1):
            finger = (np.abs(gy - p[0]) < 0.012) & (np.abs(gx - (p[1] + side * half)) < 0.003)
            img[finger] = (80, 80, 200)
        frames[i] = img
    return frames


# --------------------------------------------------------------------------- writers


def _state_quat(ep: SyntheticEpisode) -> np.ndarray:
    return np.concatenate([ep.pos, rpy_to_quat(ep.rpy), ep.gripper[:, None]], axis=1).astype(np.float32)


def _fixed(values: np.ndarray, t: pa.DataType = pa.float32()) -> pa.FixedSizeListArray:
    arr = np.ascontiguousarray(values, dtype=t.to_pandas_dtype())
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1), type=t), arr.shape[1])


def _png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def _frame_table(ep: SyntheticEpisode, episode_index: int, start_index: int, task_index: int, fps: float,
                 camera_kind: str | None, wrist: bool = False) -> pa.Table:
    n = len(ep.t)
    cols: dict[str, pa.Array] = {
        "observation.state": _fixed(_state_quat(ep)),
        "action": _fixed(ep.command),
        "next.done": pa.array(np.arange(n) == n - 1),
        "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.full(n, episode_index, dtype=np.int64)),
        "index": pa.array(np.arange(start_index, start_index + n, dtype=np.int64)),
        "task_index": pa.array(np.full(n, task_index, dtype=np.int64)),
    }
    if camera_kind == "image" and ep.frames is not None:
        data = pa.array([_png(f) for f in ep.frames], type=pa.binary())
        cols = {CAMERA: pa.StructArray.from_arrays([data, pa.nulls(n, pa.string())], names=["bytes", "path"]), **cols}
    if wrist and ep.frames is not None:
        # A wrist view stand-in: the top-down frame upside down, at half the size.
        data = pa.array([_png(f[::-2, ::2]) for f in ep.frames], type=pa.binary())
        paths = pa.array([f"frame_{i:06d}.png" for i in range(n)])
        cols[WRIST] = pa.StructArray.from_arrays([data, paths], names=["bytes", "path"])
    return pa.table(cols)


def _features(fps: float, camera_kind: str | None, size: int, wrist: bool = False) -> dict[str, Any]:
    feats: dict[str, Any] = {}
    if camera_kind == "video":
        feats[CAMERA] = {"dtype": "video", "shape": [size, size, 3], "names": ["height", "width", "channels"],
                         "info": {"video.height": size, "video.width": size, "video.codec": "h264",
                                  "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                                  "video.channels": 3, "has_audio": False}}
    elif camera_kind == "image":
        feats[CAMERA] = {"dtype": "image", "shape": [size, size, 3], "names": ["height", "width", "channel"]}
    feats.update({
        "observation.state": {"dtype": "float32", "shape": [8], "names": STATE_NAMES_QUAT},
        "action": {"dtype": "float32", "shape": [8], "names": [f"target_{n}" for n in STATE_NAMES_QUAT]},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    })
    if wrist:
        feats[WRIST] = {"dtype": "image", "shape": [3, size // 2, size // 2], "names": ["channels", "height", "width"]}
    return feats


def _with_hf_metadata(table: pa.Table) -> pa.Table:
    hf = {"info": {"features": {f.name: hf_feature(f.type) for f in table.schema}}}
    return table.replace_schema_metadata({"huggingface": json.dumps(hf)})


def _feature_stats(tables: list[pa.Table]) -> dict[str, Any]:
    out = {}
    for name in ("observation.state", "action"):
        v = np.concatenate([t.column(name).combine_chunks().flatten().to_numpy().reshape(len(t), -1) for t in tables])
        out[name] = {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
                     "std": v.std(0).tolist(), "count": [len(v)]}
    return out


def _task_indices(episodes: list[SyntheticEpisode]) -> dict[str, int]:
    tasks: dict[str, int] = {}
    for ep in episodes:
        tasks.setdefault(ep.task, len(tasks))
    return tasks


def write_lerobot_v30(root: Path, episodes: list[SyntheticEpisode], fps: float = FPS,
                      camera_kind: str | None = "video", robot_type: str = "xarm6", wrist: bool = False) -> Path:
    """A LeRobot v3.0 dataset: all episodes in one data file (row groups not aligned to episodes,
    as lerobot writes them) and, for videos, one mp4 per camera with the episodes back to back."""
    root = Path(root)
    tasks = _task_indices(episodes)
    tables, ep_rows, start, video_frames = [], [], 0, []
    for i, ep in enumerate(episodes):
        table = _frame_table(ep, i, start, tasks[ep.task], fps, camera_kind, wrist)
        tables.append(table)
        n = len(table)
        row: dict[str, Any] = {"episode_index": i, "tasks": [ep.task], "length": n, "data/chunk_index": 0,
                               "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": start + n}
        if camera_kind == "video":
            row.update({f"videos/{CAMERA}/chunk_index": 0, f"videos/{CAMERA}/file_index": 0,
                        f"videos/{CAMERA}/from_timestamp": start / fps, f"videos/{CAMERA}/to_timestamp": (start + n) / fps})
            video_frames.append(ep.frames)
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        ep_rows.append(row)
        start += n
    data = _with_hf_metadata(pa.concat_tables(tables))
    (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(data, root / "data/chunk-000/file-000.parquet", row_group_size=1000, compression="snappy")
    size = episodes[0].frames.shape[1] if episodes[0].frames is not None else 0
    if camera_kind == "video":
        write_mp4(root / f"videos/{CAMERA}/chunk-000/file-000.mp4", (f for frames in video_frames for f in frames),
                  fps=int(fps), pix_fmt="yuv420p", crf=28)
    meta = root / "meta"
    (meta / "episodes/chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(ep_rows), meta / "episodes/chunk-000/file-000.parquet")
    pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task")).to_parquet(meta / "tasks.parquet")
    (meta / "stats.json").write_text(json.dumps(_feature_stats(tables), indent=2))
    info = {
        "codebase_version": "v3.0", "robot_type": robot_type, "total_episodes": len(episodes), "total_frames": start,
        "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if camera_kind == "video" else None,
        "features": _features(fps, camera_kind, size, wrist),
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    return root


def write_lerobot_v21(root: Path, episodes: list[SyntheticEpisode], fps: float = FPS,
                      camera_kind: str | None = "image", robot_type: str = "xarm6", wrist: bool = False) -> Path:
    """A LeRobot v2.1 dataset: one Parquet file per episode, episodes / tasks / stats as JSONL."""
    root = Path(root)
    tasks = _task_indices(episodes)
    meta = root / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    start, ep_lines, stat_lines = 0, [], []
    size = episodes[0].frames.shape[1] if episodes[0].frames is not None else 0
    for i, ep in enumerate(episodes):
        table = _frame_table(ep, i, start, tasks[ep.task], fps, camera_kind, wrist)
        path = root / f"data/chunk-000/episode_{i:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_with_hf_metadata(table), path)
        if camera_kind == "video":
            write_mp4(root / f"videos/chunk-000/{CAMERA}/episode_{i:06d}.mp4", ep.frames, fps=int(fps), pix_fmt="yuv420p", crf=28)
        ep_lines.append(json.dumps({"episode_index": i, "tasks": [ep.task], "length": len(table)}))
        stat_lines.append(json.dumps({"episode_index": i, "stats": _feature_stats([table])}))
        start += len(table)
    (meta / "episodes.jsonl").write_text("\n".join(ep_lines) + "\n")
    (meta / "episodes_stats.jsonl").write_text("\n".join(stat_lines) + "\n")
    (meta / "tasks.jsonl").write_text("".join(json.dumps({"task_index": v, "task": k}) + "\n" for k, v in tasks.items()))
    info = {
        "codebase_version": "v2.1", "robot_type": robot_type, "total_episodes": len(episodes), "total_frames": start,
        "total_tasks": len(tasks), "total_videos": len(episodes) if camera_kind == "video" else 0, "total_chunks": 1,
        "chunks_size": 1000, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if camera_kind == "video" else None,
        "features": _features(fps, camera_kind, size, wrist),
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    return root


def write_plain(root: Path, episodes: list[SyntheticEpisode], formats: tuple[str, ...] = ("csv",),
                video: bool = True, t0: float = 1718000000.0) -> Path:
    """Plain recordings: one file per episode (formats cycle through csv / parquet), columns
    time, x, y, z, roll, pitch, yaw, gripper, clutch (the operator's clutch pressed), an mp4
    per episode, and episodes.jsonl naming each file and its task."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    lines = []
    for i, ep in enumerate(episodes):
        fmt = formats[i % len(formats)]
        moving = np.linalg.norm(np.diff(ep.pos, axis=0, prepend=ep.pos[:1]), axis=1) > 0
        df = pd.DataFrame({"time": t0 + 0.013 * i + ep.t, "x": ep.pos[:, 0], "y": ep.pos[:, 1], "z": ep.pos[:, 2],
                           "roll": ep.rpy[:, 0], "pitch": ep.rpy[:, 1], "yaw": ep.rpy[:, 2],
                           "gripper": ep.gripper, "clutch": moving | (np.arange(len(ep.t)) == 0)})
        name = f"ep_{i:03d}.{fmt}"
        if fmt == "csv":
            df.to_csv(root / name, index=False, float_format="%.7f")
        else:
            df.to_parquet(root / name, index=False)
        record = {"file": name, "task": ep.task}
        if video and ep.frames is not None:
            write_mp4(root / f"ep_{i:03d}.mp4", ep.frames, fps=60, pix_fmt="yuv420p", crf=28)
            record["video"] = f"ep_{i:03d}.mp4"
        lines.append(json.dumps(record))
    (root / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


def write_samples(out: Path) -> dict[str, Any]:
    """The bundled data_samples/teleop: a LeRobot v3.0 dataset and plain recordings, plus truth."""
    out = Path(out)
    lerobot_eps = [synthesize(101, TASKS[0], failed_attempts=1), synthesize(102, TASKS[1]), synthesize(103, TASKS[2])]
    plain_eps = [synthesize(201, TASKS[3], jitter_s=0.0015), synthesize(202, TASKS[2], jitter_s=0.0015),
                 synthesize(203, TASKS[0], failed_attempts=1, jitter_s=0.0015)]
    write_lerobot_v30(out / "lerobot_v3", lerobot_eps)
    write_plain(out / "plain", plain_eps, formats=("csv", "parquet"))
    truth = {
        "generator": "annotate.synth.teleop.write_samples",
        "times": "seconds from each episode's first recorded row",
        "lerobot_v3": {f"episode_{i:06d}": ep.truth for i, ep in enumerate(lerobot_eps)},
        "plain": {f"ep_{i:03d}.{('csv', 'parquet')[i % 2]}": ep.truth for i, ep in enumerate(plain_eps)},
    }
    (out / "ground_truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    return truth


def main() -> None:
    parser = argparse.ArgumentParser(description="Write the synthetic teleop samples (LeRobot v3.0 + plain) and their ground truth.")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    write_samples(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
