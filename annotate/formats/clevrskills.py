"""ClevrSkills' native on-disk episode layout: one writer, one reader.

The layout is ClevrSkills' own (see shared notes, clevrskills-format.md): a `traj_<seed>/` folder
per episode with numpy arrays, JSON files, a bz2 pickle of the oracle's solver trace and mp4
camera streams. With T control steps, observation arrays have T+1 rows (row 0 is the reset
observation) and actions T.

The writer backs the test fixtures, the benchmarks and the ManiSkill3 demo generator; the reader
is what `annotate clevrskills` uses, and reads real ClevrSkills demos and generated ones alike.
Nothing here unpickles without the restricted unpickler.
"""

from __future__ import annotations

import bz2
import json
import math
import os
import pickle
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from annotate import safe_io
from annotate.episode import EpisodeError, check_finite
from annotate.fingerprint import content_fingerprint, stat_signature
from annotate.safe_pickle import ForbiddenPickleError, PickleRefused, load_restricted
from annotate.video import write_mp4

ACTIONS = "actions.npy"
SUCCESS = "success.npy"
REWARDS = "rewards.npy"
INFO = "info.json"
EP_INFO = "ep_info.json"
TRACE = "action_trace.pickle.bz2"
EE_POSE = "agent/ee_pose.npy"
VACUUM_ON = "agent/vacuum_on.npy"
VACUUM_GRASPING = "agent/vacuum_grasping.npy"
VACUUM_READY = "agent/vacuum_ready.npy"
BASE_VIDEO = "image/base_camera/rgb.mp4"
REQUIRED = (ACTIONS, SUCCESS, INFO, EP_INFO, TRACE, EE_POSE, VACUUM_ON, VACUUM_GRASPING, VACUUM_READY)

# The task groups HyT trained on, the folder names ClevrSkills (and our generator) gives them, the
# names a reader recognises in folder names, and the paper's shares of 2 / 3 / 4 objects within a
# group (1:2:1; other counts weigh like 2 and 4). Defined here, where the reader, the generator
# and the synthetic recorder all import them without a cycle.
GROUPS = ("place-next-to", "place-on-top", "stack-tower")
GROUP_FOLDERS = {"place-next-to": "place_next_to", "place-on-top": "place_on_top", "stack-tower": "single_stack"}
GROUP_ALIASES = {
    "place-next-to": ("placenextto", "placeat", "nextto"),
    "place-on-top": ("placeontop", "ontop"),
    "stack-tower": ("singlestack", "stacktower", "stack"),
}
PAPER_OBJECT_WEIGHTS = {2: 1.0, 3: 2.0, 4: 1.0}


@dataclass
class NativeEpisode:
    """Everything of one episode the writer can write; the reader fills what annotation needs.

    Arrays follow ClevrSkills' shapes: actions (T, 7); ee_pose (T+1, 7) = [x, y, z, qw, qx, qy,
    qz] in the world frame; vacuum_on / vacuum_grasping (T+1,); vacuum_ready (T+1, cups);
    success / rewards (T,); trace: T lists of solver state dicts, top level first.
    """

    actions: np.ndarray
    ee_pose: np.ndarray
    vacuum_on: np.ndarray
    vacuum_grasping: np.ndarray
    vacuum_ready: np.ndarray
    success: np.ndarray
    trace: list[list[dict[str, Any]]]
    info: dict[str, Any]
    ep_info: dict[str, Any]
    rewards: np.ndarray | None = None
    # Optional extras the generator records (written when present, never needed by the reader).
    arrays: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. "agent/qpos.npy", "extra/actors.npy"
    action_labels: dict[int, dict[str, str]] | None = None
    videos: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (T+1, H, W, 3) uint8

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])


# --------------------------------------------------------------------------- writer


def write_episode(folder: str | Path, ep: NativeEpisode, fps: int = 20) -> Path:
    """Write `ep` as a ClevrSkills `traj_*` folder, atomically (built aside, then renamed)."""
    folder = Path(folder)
    tmp = folder.with_name(f".{folder.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)

    def save(rel: str, arr: np.ndarray) -> None:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        np.save(tmp / rel, arr)

    save(ACTIONS, np.asarray(ep.actions))
    save(SUCCESS, np.asarray(ep.success, dtype=bool))
    save(REWARDS, np.asarray(ep.rewards if ep.rewards is not None else np.zeros(ep.num_steps)))
    save(EE_POSE, np.asarray(ep.ee_pose))
    save(VACUUM_ON, np.asarray(ep.vacuum_on, dtype=bool))
    save(VACUUM_GRASPING, np.asarray(ep.vacuum_grasping, dtype=bool))
    save(VACUUM_READY, np.asarray(ep.vacuum_ready, dtype=bool))
    for rel, arr in ep.arrays.items():
        save(rel, arr)
    if ep.action_labels is not None:  # ClevrSkills pickles this dict with np.save
        np.save(tmp / "action_labels.npy", np.array(ep.action_labels, dtype=object), allow_pickle=True)
    (tmp / INFO).write_text(json.dumps(ep.info, indent=2))
    (tmp / EP_INFO).write_text(json.dumps(ep.ep_info, indent=2))
    with bz2.BZ2File(tmp / TRACE, "w") as fh:
        pickle.dump(ep.trace, fh, protocol=4)
    for camera, frames in ep.videos.items():
        write_mp4(tmp / f"image/{camera}/rgb.mp4", frames, fps=fps)
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)
    return folder


# --------------------------------------------------------------------------- reader


def signature(folder: Path) -> str:
    """A cheap change detector for resume: names, sizes and mtimes of the episode's files."""
    return stat_signature((rel, folder / rel) for rel in (*REQUIRED, BASE_VIDEO))


def fingerprint(folder: Path) -> str:
    """Content hash of the files annotation depends on (recorded in the manifest)."""
    return content_fingerprint(((rel, folder / rel) for rel in (*REQUIRED, BASE_VIDEO)), labelled=True)


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object file, through the bounded, UTF-8, depth-limited loader (never a FIFO)."""
    try:
        return safe_io.load_json(path)
    except safe_io.InputFileError as exc:
        raise EpisodeError(exc.file, exc.reason) from None


def npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, data offset) from a .npy header, reading nothing else."""
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            shape, _, dtype = np.lib.format._read_array_header(fh, version)
        return tuple(shape), dtype, fh.tell()


def _load_npy(folder: Path, rel: str, rows: int | None = None, what: str = "") -> np.ndarray:
    """A numeric .npy array whose header is checked before anything is allocated: numbers only
    (no pickled objects), the data the shape declares present in full, and, when the episode's
    length is known, `rows` rows. A 128-byte file declaring (10**9, 7) costs nothing."""
    path = folder / rel
    if not path.exists():
        raise EpisodeError(path, "missing file")
    try:
        shape, dtype, offset = npy_header(path)
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise EpisodeError(path, f"unreadable or truncated .npy array ({exc})") from None
    if dtype.hasobject or dtype.kind not in "biuf" or dtype.fields is not None:
        raise EpisodeError(path, f"holds {dtype} values; expected a plain numeric or boolean array")
    declared = math.prod(shape) * dtype.itemsize
    held = path.stat().st_size - offset
    if declared != held:
        raise EpisodeError(path, f"unreadable or truncated .npy array: its header declares shape {shape} of {dtype} "
                                 f"({declared:,} bytes) but the file holds {held:,} bytes of data")
    if rows is not None and (not shape or shape[0] != rows):
        raise EpisodeError(path, f"has shape {shape}, expected {rows} rows ({what})")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise EpisodeError(path, f"unreadable or truncated .npy array ({exc})") from None


def _expect_rows(folder: Path, rel: str, arr: np.ndarray, rows: int, cols: int | None, what: str) -> None:
    shape_ok = arr.ndim == (1 if cols is None else 2) and arr.shape[0] == rows
    if cols not in (None, -1):
        shape_ok = shape_ok and arr.shape[1] == cols
    if not shape_ok:
        want = f"({rows},)" if cols is None else f"({rows}, {'k' if cols == -1 else cols})"
        raise EpisodeError(folder / rel, f"has shape {arr.shape}, expected {want} ({what})")


def _flat(arr: np.ndarray) -> np.ndarray:
    """(N, 1) -> (N,): some recorders keep a trailing singleton axis on per-step flags."""
    return arr.reshape(-1) if arr.ndim == 2 and arr.shape[1] == 1 else arr


def _flags(folder: Path, rel: str, arr: np.ndarray) -> np.ndarray:
    """A per-step flag array as bool: stored as bool or as 0 / 1 numbers, nothing else (strings
    such as "False" would all read as true)."""
    if arr.dtype.kind not in "biuf" or (arr.dtype.kind != "b" and not np.isin(arr, (0, 1)).all()):
        raise EpisodeError(folder / rel, f"holds {arr.dtype} values, expected booleans (or 0 / 1)")
    return arr.astype(bool)


def read_episode(folder: str | Path) -> NativeEpisode:
    """Read and check the parts of an episode that annotation needs; EpisodeError on any problem."""
    folder = Path(folder)
    actions = _load_npy(folder, ACTIONS)
    if actions.ndim != 2 or actions.shape[1] != 7:
        raise EpisodeError(folder / ACTIONS, f"has shape {actions.shape}, expected (T, 7)")
    t = actions.shape[0]
    if t == 0:
        raise EpisodeError(folder / ACTIONS, "zero-step episode (no actions)")
    obs_rows = f"T+1 observation rows, T = {t} from {ACTIONS}"
    ee_pose = _load_npy(folder, EE_POSE, t + 1, obs_rows)
    _expect_rows(folder, EE_POSE, ee_pose, t + 1, 7, obs_rows)
    vacuum_on = _flat(_load_npy(folder, VACUUM_ON, t + 1, obs_rows))
    _expect_rows(folder, VACUUM_ON, vacuum_on, t + 1, None, obs_rows)
    grasping = _flat(_load_npy(folder, VACUUM_GRASPING, t + 1, obs_rows))
    _expect_rows(folder, VACUUM_GRASPING, grasping, t + 1, None, obs_rows)
    ready = _load_npy(folder, VACUUM_READY, t + 1, obs_rows)
    ready = ready.reshape(-1, 1) if ready.ndim == 1 else ready
    _expect_rows(folder, VACUUM_READY, ready, t + 1, -1, obs_rows)
    success = _flat(_load_npy(folder, SUCCESS, t, f"one per action, T = {t}"))
    _expect_rows(folder, SUCCESS, success, t, None, f"one per action, T = {t}")
    check_finite("end-effector pose", folder / EE_POSE, ee_pose)
    check_finite("actions", folder / ACTIONS, actions)
    info = read_json(folder / INFO)
    ep_info = read_json(folder / EP_INFO)
    trace = read_trace(folder / TRACE, t)
    return NativeEpisode(
        actions=actions, ee_pose=ee_pose, vacuum_on=_flags(folder, VACUUM_ON, vacuum_on),
        vacuum_grasping=_flags(folder, VACUUM_GRASPING, grasping), vacuum_ready=_flags(folder, VACUUM_READY, ready),
        success=_flags(folder, SUCCESS, success), trace=trace,
        info=info, ep_info=ep_info,
    )


# What a trace may take, decompressed: real ClevrSkills and generated traces hold 1-2 KB per step
# (solver states with a few small arrays), so 64 KB a step is ample and a 2 GiB bomb is not.
TRACE_BYTES_PER_STEP = 64 << 10
TRACE_BYTES_BASE = 4 << 20


def trace_budget(num_steps: int) -> int:
    """The most bytes a trace of `num_steps` steps may decompress to (and any array in it take)."""
    return TRACE_BYTES_BASE + TRACE_BYTES_PER_STEP * num_steps


def read_trace(path: Path, num_steps: int) -> list[list[dict[str, Any]]]:
    """The solver trace: one list of solver states (top level first) per action."""
    if not path.exists():
        raise EpisodeError(path, "missing file")
    try:
        trace = load_restricted(path, max_bytes=trace_budget(num_steps))
    except ForbiddenPickleError as exc:
        raise EpisodeError(path, f"refused: forbidden global {exc.module}.{exc.name} in the pickle") from None
    except PickleRefused as exc:
        raise EpisodeError(path, f"refused: {exc.reason} (a trace of {num_steps} steps)") from None
    except (pickle.UnpicklingError, EOFError, OSError, ValueError, TypeError, AttributeError, ImportError) as exc:
        raise EpisodeError(path, f"unreadable or truncated pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(trace, list):
        raise EpisodeError(path, f"expected a list of per-step solver states, found {type(trace).__name__}")
    if len(trace) != num_steps:
        raise EpisodeError(path, f"has {len(trace)} steps, expected {num_steps} (one per action)")
    for step, levels in enumerate(trace):
        if not isinstance(levels, list) or not levels or not all(isinstance(s, dict) for s in levels):
            raise EpisodeError(path, f"step {step}: expected a non-empty list of solver state dicts")
        for s in levels:
            if "solver_class" not in s or "solver_random_id" not in s:
                raise EpisodeError(path, f"step {step}: a solver state lacks solver_class / solver_random_id")
    return trace
