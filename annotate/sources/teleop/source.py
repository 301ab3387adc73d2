"""`annotate teleop`: teleoperated pick-and-place demos -> HyT thoughts per 10 Hz step.

Per episode, as the paper's appendix does it: resample the recording (60 Hz) to --fps-out (10 Hz,
or the input's own rate when that is lower) from its timestamps, build actions [dx, dphi, gripper]
from consecutive end-effector poses, drop no-motion steps, find the pick-and-place cycles (grasp /
release and the three keyframes of each, keyframes.py) from the gripper, and label each cycle's
four subtasks ("Move to the {obj1}", "Pick up the {obj1}", "Move {position} the {obj2}", "Place
object {position} the {obj2}" for the paper's task form; words.py for free-form tasks and --llm),
with "move: {direction}" on the two moving ones.

How the source's own columns map onto the output (after resampling and filtering, so row t is
the recorded row `source.frame_index[t]`):

* observation.state = [x, y, z, roll, pitch, yaw, gripper] of the recorded row (radians, the
  robot base frame of the recording), action = [dx, dy, dz, droll, dpitch, dyaw, gripper] to the
  next kept row (see actions.py); timestamp / frame_index / episode_index / index / task_index
  are rebuilt at --fps-out; the recorded time and row are kept as source.timestamp and
  source.frame_index.
* Every other column of a LeRobot input passes through under its own name, or as
  `source.<name>` where ours has that name (its observation.state and action become
  source.observation.state and source.action). Plain recordings pass through the columns every
  episode file has, except the ones read as time / position / orientation / gripper.
* Cameras: with --images jpeg the --camera stream (default: the first one) becomes
  observation.images.base at --image-size, like every source; other LeRobot cameras pass through
  under their own names (stored image bytes as they are, video frames decoded to JPEG).

Row t pairs observation t with action t; the final observation (after the last action) is not a
row, but it is the end point of the last subtask for the motion words.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from pathlib import Path
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from annotate import safe_io
from annotate.episode import AnnotatedEpisode, EpisodeError, EpisodeRef, check_finite
from annotate.labels.gripper import GripperThresholds, closure
from annotate.labels.motion import MotionThresholds
from annotate.shards.schema import IMAGE_TYPE, LEROBOT_LANGUAGE_COLUMNS, frame_schema, lerobot_type
from annotate.sources.base import Listing, SourceSpec, Stage, in_process
from annotate.labels.kinematics import ROBOTS
from annotate.sources.teleop import ee_layouts, joints, lerobot, plain
from annotate.sources.teleop.joints import FkRequest, JointSpec
from annotate.sources.teleop.frame_columns import COLUMNS, OPTIONAL_COLUMNS
from annotate.sources.teleop.actions import ACTION_NAMES, StillTolerance, filter_no_motion
from annotate.sources.teleop.columns import Catalog, ColumnError, Pick, extract, resolve_role
from annotate.sources.teleop.frames import image_bytes_to_jpeg, video_frames_at, video_frames_by_index
from annotate.sources.teleop.keyframes import KeyframeError, cycle_segments, find_cycles, on_steps
from annotate.sources.teleop.layout import (EPISODES_FILES, LEROBOT_INDEX_COLUMNS, PLAIN, Camera, InputLayout, LayoutError,
                                            detect_kind, find_episodes_file)
from annotate.sources.teleop.resample import TimestampError, detect_fps, output_rate_detected, resample
from annotate.sources.teleop.words import TaskWords, task_words
from annotate.subset import Strata
from annotate.rotations import quat_to_rpy, wrap_angle
from annotate.thoughts.templates import step_labels, task_prompt

NAME = "teleop"
STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
BASE_IMAGE = "observation.images.base"
EPISODE_FIELDS = [
    "source_key", "source_format", "source_episode_index", "task_group", "num_objects", "obj1", "position", "obj2",
    "source_fingerprint", "fps_in", "source_rows", "resampled_steps", "no_motion_filtered", "grasp_attempts",
    "near_grasp_step", "grasp_step", "near_release_step", "release_step",
    "near_grasp_time_s", "grasp_time_s", "near_release_time_s", "release_time_s", "num_subtasks",
    "num_cycles", "task_words", "task_words_fallback", "cycles", "ee_source",
]
JOINT_POSITIONS = OPTIONAL_COLUMNS[0].name  # the joints forward kinematics read, radians, in the URDF's order
KEYFRAME_LABELS = ("near_grasp", "grasp", "near_release", "release")


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class Columns:
    """The resolved roles: which spec each one resolved to and its picks."""

    timestamp: tuple[str, tuple[Pick, ...]] | None
    position: tuple[str, tuple[Pick, ...]] | None  # None: the pose comes from the joints (TeleopOptions.joints)
    orientation: tuple[str, tuple[Pick, ...]] | None
    gripper: tuple[str, tuple[Pick, ...]]

    def used(self) -> set[str]:
        roles = [r for r in (self.position, self.orientation, self.gripper, self.timestamp) if r is not None]
        return {p.column for _, picks in roles for p in picks}

    def as_dict(self) -> dict[str, str | None]:
        return {"timestamp": self.timestamp[0] if self.timestamp else None,
                "position": self.position[0] if self.position else None,
                "orientation": self.orientation[0] if self.orientation else None, "gripper": self.gripper[0]}


@dataclass(frozen=True)
class Passthrough:
    """One source column written alongside ours: where it comes from and what it is called."""

    source: str
    name: str
    type: pa.DataType
    camera: Camera | None = None  # set for camera streams (written as images)


@dataclass(frozen=True)
class TeleopOptions:
    layout: InputLayout
    columns: Columns
    fps_out: float = 10.0
    fps_in: float | None = None
    keyframe_cm: float = 3.0
    angles: str = "rad"  # rad | deg, for roll / pitch / yaw columns
    quat_order: str = "xyzw"  # component order of a 4-value orientation
    gripper_open_value: float | None = None  # None until gripper_polarity.resolve infers it
    gripper_closed_value: float | None = None
    gripper: GripperThresholds = GripperThresholds()
    still: StillTolerance = StillTolerance()
    max_gap_s: float = 0.5
    axes: str = "x,y,z"  # recording axes that point forward, left, up
    images: str = "jpeg"
    image_size: int = 224
    camera: str | None = None  # base camera key, resolved by make_options
    thresholds: MotionThresholds = MotionThresholds()
    passthrough: tuple[Passthrough, ...] = field(default=())
    fps_requested: float | None = None  # --fps-out as given; fps_out is lower when the input is slower
    # (task, words) from --llm, resolved in the driver for every listed task; () without --llm
    task_words: tuple[tuple[str, TaskWords], ...] = ()
    task_reader: str = "parser"  # what worded the tasks: "parser", or the --llm model, prompts and answers' digest
    # (task, why the parser worded it) for the tasks --llm's model did not word (answers invalid, call failed)
    task_word_fallbacks: tuple[tuple[str, str], ...] = ()
    joints: JointSpec | None = None  # forward kinematics, when the pose comes from the joints
    pose_layout: str | None = None  # the recognised end-effector layout (ee_layouts.py), if any
    orientation_kind: str = "rpy"  # rpy | rotvec (LIBERO-style axis-angle) | quat (4 values)

    @property
    def ee_source(self) -> str:
        """hyt/ee_source: "fk:<robot or urdf>:<link>" or "dataset:<columns>"."""
        if self.joints is not None:
            return self.joints.ee_source
        return f"dataset:{self.columns.position[0]};{self.columns.orientation[0]}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "input": str(self.layout.root), "input_format": self.layout.kind, "columns": self.columns.as_dict(), "fps_out": self.fps_out,
            "fps_in": self.fps_in, "keyframe_cm": self.keyframe_cm, "angles": self.angles, "quat_order": self.quat_order,
            "gripper_open_value": self.gripper_open_value, "gripper_closed_value": self.gripper_closed_value,
            "close_at": self.gripper.close_at, "open_at": self.gripper.open_at, "max_attempts": self.gripper.max_attempts,
            "still_m": self.still.still_m, "still_rad": self.still.still_rad, "still_gripper": self.still.still_gripper,
            "max_gap_s": self.max_gap_s, "axes": self.axes, "images": self.images, "image_size": self.image_size,
            "camera": self.camera, "close_cm": self.thresholds.close_cm, "axis_cm": self.thresholds.axis_cm,
            "passthrough": {p.name: p.source for p in self.passthrough},
            "ee_source": self.ee_source, "pose_layout": self.pose_layout, "orientation_kind": self.orientation_kind,
            "joints": None if self.joints is None else {
                "robot": self.joints.robot, "urdf": self.joints.urdf, "ee": self.joints.ee.describe(),
                "joint_names": list(self.joints.joint_names), "units": self.joints.units, "match": self.joints.match,
                "columns": [[p.column, p.entry] for p in self.joints.picks]},
            "fps_out_requested": self.fps_requested if self.fps_requested is not None else self.fps_out,
            "task_reader": self.task_reader,
        }


def parse_axes(axes: str) -> tuple[np.ndarray, np.ndarray]:
    """'x,y,z' / '-y,x,z' -> (column index, sign) of the recording axis along forward, left, up."""
    items = [a.strip().lower() for a in axes.split(",")]
    if len(items) != 3 or sorted(a.lstrip("+-") for a in items) != ["x", "y", "z"]:
        raise ValueError(f"--axes {axes!r}: give the recording axes along forward, left, up, e.g. x,y,z or -y,x,z")
    index = np.array(["xyz".index(a.lstrip("+-")) for a in items])
    sign = np.array([-1.0 if a.startswith("-") else 1.0 for a in items])
    return index, sign


def reserved_names() -> set[str]:
    """Our column names: an input column of the same name is passed through as source.<name>."""
    return {f.name for f in (*frame_schema().fields, *COLUMNS, *OPTIONAL_COLUMNS, pa.field(BASE_IMAGE, IMAGE_TYPE))}


def output_names(names: Sequence[str]) -> dict[str, str]:
    """The name each pass-through input column is written under, all distinct from ours and from
    each other: one named like ours becomes source.<name> (action -> source.action); one named
    like a name already taken (an input column called source.action, beside the renamed action)
    gets source. in front until it is free (source.source.action). The columns named like ours
    are placed first, so a column keeps the same output name whatever the input's column order."""
    ours = reserved_names()
    taken = set(ours)
    out: dict[str, str] = {}
    for name in [n for n in names if n in ours] + [n for n in names if n not in ours]:
        candidate = f"source.{name}" if name in ours else name
        while candidate in taken:
            candidate = f"source.{candidate}"
        taken.add(candidate)
        out[name] = candidate
    return out


def make_options(layout: InputLayout, specs: dict[str, str | None], **kwargs: Any) -> TeleopOptions:
    """Resolve the column roles and the pass-through columns of an input; ColumnError / ValueError
    with what to do when they cannot be resolved."""
    catalog = Catalog.from_schema(layout.schema, layout.names, layout.vector_sizes)
    fps_in = kwargs.get("fps_in")
    pose = end_effector(layout, catalog, specs, kwargs.pop("fk", None))
    try:
        ts = resolve_role("timestamp", specs.get("timestamp"), catalog)
    except ColumnError:
        if specs.get("timestamp") or fps_in is None:
            raise
        ts = None  # no timestamp column: rows are 1 / --fps-in apart
    columns = Columns(
        timestamp=(ts[0], tuple(ts[1])) if ts else None,
        position=pose.position, orientation=pose.orientation,
        gripper=_frozen(resolve_role("gripper", specs.get("gripper") or pose.gripper, catalog)),
    )
    parse_axes(kwargs.get("axes", "x,y,z"))
    images = kwargs.get("images", "jpeg")
    camera = kwargs.pop("camera", None)
    if images == "jpeg" and layout.cameras:
        keys = [c.key for c in layout.cameras]
        if camera is None:
            camera = keys[0]
        elif camera not in keys:
            raise ValueError(f"--camera {camera!r} is not a camera of {layout.root}; cameras: {', '.join(keys)}")
    elif camera is not None and images == "jpeg":
        raise ValueError(f"--camera {camera!r}: {layout.root} has no cameras")
    else:
        camera = None
    found: list[Passthrough] = []  # named as in the input until output_names renames them
    camera_keys = {c.key for c in layout.cameras}
    if layout.kind == PLAIN:
        used = columns.used()
        types = {f.name: f.type for f in layout.schema}
        for name in layout.common:
            if name not in used:
                _pass(found, name, name, types[name])
    else:
        for f in layout.schema:
            if f.name in LEROBOT_INDEX_COLUMNS or f.name in camera_keys:
                continue
            ftype = f.type
            if (pa.types.is_list(ftype) or pa.types.is_large_list(ftype)) and f.name in layout.vector_sizes:
                # Older LeRobot files store fixed-shape vectors as variable lists; info.json has the shape.
                ftype = pa.list_(ftype.value_type, layout.vector_sizes[f.name])
            _pass(found, f.name, f.name, ftype)
    if camera is not None:
        for cam in layout.cameras:
            if cam.key != camera:
                found.append(Passthrough(cam.key, cam.key, IMAGE_TYPE, cam))
    names = output_names([p.source for p in found])
    passthrough = [replace(p, name=names[p.source]) for p in found]
    return TeleopOptions(layout=layout, columns=columns, camera=camera, passthrough=tuple(passthrough),
                         images=images if camera is not None else "none", joints=pose.joints, pose_layout=pose.layout,
                         orientation_kind=pose.orientation_kind, **{k: v for k, v in kwargs.items() if k != "images"})


@dataclass(frozen=True)
class _Pose:
    """Where the end effector comes from: dataset columns, or the joints through a URDF."""

    position: tuple[str, tuple[Pick, ...]] | None
    orientation: tuple[str, tuple[Pick, ...]] | None
    gripper: str | None = None  # the detected layout's gripper spec
    joints: JointSpec | None = None
    layout: str | None = None
    orientation_kind: str = "rpy"


def end_effector(layout: InputLayout, catalog: Catalog, specs: dict[str, str | None], fk: FkRequest | None) -> _Pose:
    """The pose source of a run: --robot / --urdf (forward kinematics), else --position /
    --orientation, else a recognised layout (ee_layouts.py), else the default column names;
    ColumnError naming both ways when there is neither a pose nor a robot model."""
    if fk is not None and (fk.robot or fk.urdf):
        if specs.get("position") or specs.get("orientation"):
            raise ColumnError("--position / --orientation and --robot / --urdf both given: the end effector comes "
                              "either from pose columns or from the joints, pass one of them")
        # A DROID-style dataset read through its joints keeps the layout's own gripper column.
        detected = ee_layouts.detect(catalog)
        return _Pose(None, None, gripper=detected.gripper if detected is not None else None,
                     joints=joints.resolve(fk, catalog, layout.root, specs.get("joints")))
    if specs.get("joints"):
        raise ColumnError("--joints needs --robot NAME or --urdf FILE --ee-link LINK (the robot whose joints they are)")
    detected = ee_layouts.detect(catalog) if not (specs.get("position") or specs.get("orientation")) else None
    if detected is not None:
        return _Pose(_frozen(resolve_role("position", detected.position, catalog)),
                     _frozen(resolve_role("orientation", detected.orientation, catalog)), detected.gripper,
                     layout=detected.name, orientation_kind=detected.orientation_kind)
    try:
        position = _frozen(resolve_role("position", specs.get("position"), catalog))
        orientation = _frozen(resolve_role("orientation", specs.get("orientation"), catalog))
    except ColumnError as exc:
        if specs.get("position") or specs.get("orientation"):
            raise
        raise ColumnError(f"{exc}. No end-effector pose found: pass --position COLS --orientation COLS, or, for a "
                          "joint-only dataset, --robot NAME (" + ", ".join(ROBOTS) + ") or --urdf FILE --ee-link LINK") from None
    return _Pose(position, orientation, orientation_kind="quat" if len(orientation[1]) == 4 else "rpy")


def _pass(passthrough: list[Passthrough], source: str, name: str, ftype: pa.DataType) -> None:
    """Pass a source column through as the LeRobot dtype it fits; one with none (nested lists,
    structs, binaries) stays out, since LeRobot could not open a dataset declaring it."""
    out = ftype if source in LEROBOT_LANGUAGE_COLUMNS else lerobot_type(ftype)
    if out is not None:
        passthrough.append(Passthrough(source, name, out))


def _frozen(resolved: tuple[str, list[Pick]]) -> tuple[str, tuple[Pick, ...]]:
    return resolved[0], tuple(resolved[1])


# --------------------------------------------------------------------------- listing


def open_input(root: Path, map_items: Any = None) -> tuple[InputLayout, list[EpisodeRef], list[dict[str, str]]]:
    """The input's layout, a cheap ref per episode, and the episodes refused while listing.
    `map_items(fn, items)`: runs listing work on the executor (a LeRobot v3.0 dataset's
    meta/episodes rows are checked there, part by part); the refs then carry their episode's
    locator, so no worker lists the dataset again."""
    root = Path(root)
    if not root.is_dir():
        raise LayoutError(f"--input {root} is not a folder")
    kind = detect_kind(root)
    if kind is None:
        inside = sorted(d.name for d in root.iterdir() if d.is_dir() and _is_dataset(d))
        hint = f"; it holds {', '.join(d + '/' for d in inside)}: pass one of them as --input" if inside else ""
        raise LayoutError(
            f"--input {root} is neither a LeRobot dataset (meta/info.json) nor a folder of plain recordings "
            f"with an episodes file ({', '.join(EPISODES_FILES)}){hint}"
        )
    if kind == PLAIN:
        eps, rejects = plain.read_episodes_file(root)
        layout, more = plain.open_layout(root, eps)
        rejects += more
        bad = {r["episode"] for r in more}
        refs = [EpisodeRef(NAME, ep.key, ep.file, plain.signature(ep)) for ep in eps if ep.key not in bad]
        return layout, refs, rejects
    layout = lerobot.open_layout(root, kind)
    files: dict = {}  # v3.0 episodes share their data and video files: one stat per file
    if map_items is None:
        refs = [EpisodeRef(NAME, lerobot.episode_key(ep.index), ep.data_file, lerobot.signature(ep, files))
                for ep in lerobot.episodes(layout)]
        return layout, refs, lerobot.listing_rejects(layout)
    eps, rejects = lerobot._read_episodes(root, kind, map_items)
    refs = [EpisodeRef(NAME, lerobot.episode_key(ep.index), ep.data_file, lerobot.signature(ep, files),
                       locator=lerobot.locator(ep)) for ep in eps]
    return layout, refs, rejects


def _is_dataset(folder: Path) -> bool:
    try:
        return detect_kind(folder) is not None
    except LayoutError:
        return True


@lru_cache(maxsize=4)
def _plain_episodes(root: str, stamp: tuple[int, int]) -> dict[str, plain.PlainEpisode]:
    eps, _ = plain.read_episodes_file(Path(root))
    return {ep.key: ep for ep in eps}


def _plain_episode(layout: InputLayout, key: str) -> plain.PlainEpisode:
    path = find_episodes_file(layout.root)
    st = path.stat() if path else None
    found = _plain_episodes(str(layout.root), (st.st_mtime_ns, st.st_size) if st else (0, 0)).get(key)
    if found is None:
        raise EpisodeError(layout.root, f"episode {key} is no longer in the episodes file")
    return found


# --------------------------------------------------------------------------- one episode


@dataclass
class _Loaded:
    file: Path
    task: str
    table: pa.Table
    fingerprint: str
    source_index: int
    lerobot_episode: lerobot.LeRobotEpisode | None = None
    plain_episode: plain.PlainEpisode | None = None
    joints: np.ndarray | None = None  # (N, J) radians, when the pose comes from forward kinematics


def _load(ref: EpisodeRef, layout: InputLayout) -> _Loaded:
    if layout.kind == PLAIN:
        ep = _plain_episode(layout, ref.key)
        return _Loaded(ep.file, ep.task, plain.read_table(layout, ep), plain.fingerprint(ep), -1, plain_episode=ep)
    ep = lerobot.episode_of(ref, layout)
    if len(ep.tasks) != 1:
        raise EpisodeError(ep.data_file, f"episode {ep.index} has {len(ep.tasks)} tasks {list(ep.tasks)}; a teleop episode needs exactly one")
    table = lerobot.read_episode_table(layout, ep)
    return _Loaded(ep.data_file, ep.tasks[0], table, lerobot.fingerprint(table), ep.index, lerobot_episode=ep)


def _role(table: pa.Table, file: Path, role: str, picks: tuple[Pick, ...]) -> np.ndarray:
    missing = sorted({p.column for p in picks} - set(table.column_names))
    if missing:
        raise EpisodeError(file, f"no column {', '.join(missing)} for the {role}; columns found: {', '.join(table.column_names)}")
    try:
        values = extract(table, list(picks))
    except (ColumnError, pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        raise EpisodeError(file, f"{role}: {exc}") from None
    check_finite(role, file, values)
    return values


def gripper_readings(ref: EpisodeRef, options: TeleopOptions) -> np.ndarray:
    """One episode's raw gripper column, read and checked as annotation reads it (for the
    polarity inference, which must see the same values)."""
    loaded = _load(ref, options.layout)
    return _role(loaded.table, loaded.file, "gripper", options.columns.gripper[1])[:, 0]


def _poses(loaded: _Loaded, options: TeleopOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(timestamps, positions, roll/pitch/yaw in radians, gripper) of every recorded row."""
    table, file, cols = loaded.table, loaded.file, options.columns
    if cols.timestamp is not None:
        t = _role(table, file, "timestamp", cols.timestamp[1])[:, 0]
    else:
        t = np.arange(len(table)) / float(options.fps_in)
    if options.joints is not None:
        pos, rpy = joints.poses(loaded.joints, options.joints)
        return t, pos, rpy, _role(table, file, "gripper", cols.gripper[1])[:, 0]
    pos = _role(table, file, "position", cols.position[1])
    ori = _role(table, file, "orientation", cols.orientation[1])
    grip = _role(table, file, "gripper", cols.gripper[1])[:, 0]
    if options.orientation_kind == "rotvec":
        return t, pos, ee_layouts.rotvec_to_rpy(ori), grip
    if ori.shape[1] == 4:
        quat = ori if options.quat_order == "xyzw" else ori[:, [1, 2, 3, 0]]
        try:
            rpy = quat_to_rpy(quat)
        except ValueError as exc:
            raise EpisodeError(file, f"orientation: {exc}") from None
    else:
        rpy = wrap_angle(np.deg2rad(ori) if options.angles == "deg" else ori)
    return t, pos, rpy, grip


# Readings may overshoot the declared open / closed values by this share of the range (sensor
# noise); further out the declared range is wrong and grasp / release would be found in the
# wrong places, so the episode is rejected rather than clipped.
GRIPPER_SLACK = 0.05


def _check_gripper_range(grip: np.ndarray, file: Path, options: TeleopOptions) -> None:
    lo, hi = sorted((options.gripper_open_value, options.gripper_closed_value))
    slack = GRIPPER_SLACK * (hi - lo)
    bad = np.flatnonzero((grip < lo - slack) | (grip > hi + slack))
    if bad.size:
        row = int(bad[0])
        raise EpisodeError(file, f"gripper column {options.columns.gripper[0]}: {bad.size} readings outside the gripper range "
                                 f"[{lo:g}, {hi:g}] (first {grip[row]:g} at row {row}); if the range is wrong, pass the "
                                 "gripper's real --gripper-open-value and --gripper-closed-value")


# A gripper whose readings span less than this share of its open..closed range never grasped.
GRIPPER_MIN_TRAVEL = 0.10


def _check_gripper_moves(grip: np.ndarray, file: Path, options: TeleopOptions) -> None:
    """Reject an episode whose gripper never moves, whatever its encoding (open, closed or
    mid-range all along: nothing was grasped and released)."""
    o, c = options.gripper_open_value, options.gripper_closed_value
    lo, hi = (float(v) for v in np.percentile(grip, [1.0, 99.0]))
    if hi - lo >= GRIPPER_MIN_TRAVEL * abs(o - c):
        return
    level = (float(np.median(grip)) - o) / (c - o)
    state = "never closes" if level < 0.5 else "never opens"
    raise EpisodeError(file, f"no grasp: the gripper {state} (it never moves: column {options.columns.gripper[0]} stays "
                             f"within [{lo:g}, {hi:g}] of its range {o:g} open .. {c:g} closed)")


def annotate_episode(ref: EpisodeRef, options: TeleopOptions) -> AnnotatedEpisode:
    if options.gripper_open_value is None or options.gripper_closed_value is None:
        raise ValueError("the gripper range is not resolved; run gripper_polarity.resolve on the options first")
    layout = options.layout
    loaded = _load(ref, layout)
    file = loaded.file
    if len(loaded.table) < 2:
        raise EpisodeError(file, f"{len(loaded.table)} recorded rows; an episode needs at least 2")
    words = _llm_words(options.task_words).get(loaded.task) or task_words(loaded.task)
    if options.joints is not None:
        loaded.joints = joints.joint_values(loaded.table, file, options.joints)
    t, pos, rpy, grip = _poses(loaded, options)
    _check_gripper_range(grip, file, options)
    _check_gripper_moves(grip, file, options)
    try:
        res = resample(t, options.fps_out, options.fps_in, options.max_gap_s)
    except TimestampError as exc:
        raise EpisodeError(file, str(exc)) from None
    rows = res.rows
    pose = np.concatenate([pos[rows], rpy[rows]], axis=1)
    try:
        clos = closure(grip[rows], options.gripper_open_value, options.gripper_closed_value)
    except ValueError as exc:
        raise EpisodeError(file, str(exc)) from None
    steps = filter_no_motion(pose, grip[rows], clos, options.still)
    num_steps = len(steps.actions)
    if num_steps < 2:
        raise EpisodeError(file, f"only {num_steps} step(s) move after resampling to {options.fps_out:g} Hz and dropping "
                                 f"{steps.filtered} no-motion steps")
    obs = steps.observations  # into the resampled frames, T + 1
    src_rows = rows[obs]  # into the recorded rows, T + 1
    try:
        # On every recorded row (the grasp and release positions at the recording's rate, not the
        # output's), then on the output steps.
        full = closure(grip, options.gripper_open_value, options.gripper_closed_value)
        found = on_steps(find_cycles(full, pos, options.keyframe_cm, options.gripper), src_rows)
    except KeyframeError as exc:
        raise EpisodeError(file, str(exc)) from None
    cycles = found.cycles
    ops = [words.operation(i) for i in range(len(cycles))]
    segments = cycle_segments(found, num_steps, words.for_cycles(len(cycles)), [(o.obj, o.target) for o in ops])
    axis_index, axis_sign = parse_axes(options.axes)
    base_positions = pos[src_rows][:, axis_index] * axis_sign
    labels = step_labels(segments, base_positions, options.thresholds)

    kept = src_rows[:num_steps]
    t_rel = t - t[0]
    state = np.concatenate([pos[kept], rpy[kept], grip[kept, None]], axis=1)
    keyframe = np.full(num_steps, "", dtype=object)  # '' off keyframes: no nulls in LeRobot features
    for kf in cycles:
        for label, step in zip(KEYFRAME_LABELS, (kf.near_grasp, kf.grasp, kf.near_release, kf.release)):
            if step < num_steps and (keyframe[step] == "" or label in ("grasp", "release")):
                keyframe[step] = label
    source_frame = (loaded.table.column("frame_index").to_numpy()[kept].astype(np.int64)
                    if layout.kind != PLAIN and "frame_index" in loaded.table.column_names else kept.astype(np.int64))
    columns: dict[str, Any] = {
        "observation.state": state.astype(np.float32),
        "action": steps.actions.astype(np.float32),
        "timestamp": (np.arange(num_steps) / options.fps_out).astype(np.float32),
        "frame_index": np.arange(num_steps, dtype=np.int64),
        "task_prompt": np.full(num_steps, task_prompt(loaded.task), dtype=object),
        **labels,
        "gripper_closed": found.closed[:num_steps],
        "keyframe": keyframe,
        "source.frame_index": source_frame,
        "source.timestamp": t[kept].astype(np.float64),
    }
    columns.update(_passthrough_columns(loaded, options, kept, t))
    if loaded.joints is not None:
        columns[JOINT_POSITIONS] = loaded.joints[kept].astype(np.float32)
    if options.camera is not None:
        columns[BASE_IMAGE] = _camera_frames(loaded, options, layout.camera(options.camera), kept, t, options.image_size)

    obs_time = t_rel[src_rows]
    first, op = cycles[0], words.operation(0)
    episode = {
        "source_key": ref.key,
        "source_format": layout.kind,
        "source_episode_index": loaded.source_index,
        "task_group": op.relation or "",
        "num_objects": len({n for o in ops for n in (o.obj, o.target) if n}),
        "obj1": op.obj or "",
        "position": op.relation or "",
        "obj2": op.target or "",
        "source_fingerprint": loaded.fingerprint,
        "fps_in": round(res.fps_in, 4),
        "source_rows": len(loaded.table),
        "resampled_steps": len(rows) - 1,
        "no_motion_filtered": steps.filtered,
        "grasp_attempts": found.attempts,
        **_keyframe_fields(first, obs_time),
        "num_subtasks": len(segments),
        "num_cycles": len(cycles),
        "task_words": words.form,
        "task_words_fallback": dict(options.task_word_fallbacks).get(loaded.task, ""),
        "cycles": json.dumps([{"object": o.obj, "relation": o.relation, "target": o.target, "attempts": kf.attempts,
                               **_keyframe_fields(kf, obs_time), **_since_fields(kf, obs_time)}
                              for kf, o in zip(cycles, ops)], sort_keys=True),
        "ee_source": options.ee_source,
    }
    return AnnotatedEpisode(ref=ref, task=" ".join(loaded.task.split()), columns=columns, segments=segments, episode=episode)


_WORDS: list[Any] = [None, {}]  # the last options' --llm words as a dict (kept by identity, not hashed)


def _llm_words(pairs: tuple[tuple[str, TaskWords], ...]) -> dict[str, TaskWords]:
    if _WORDS[0] is not pairs:
        _WORDS[0], _WORDS[1] = pairs, dict(pairs)
    return _WORDS[1]


def _keyframe_fields(kf: Any, obs_time: np.ndarray) -> dict[str, Any]:
    """A cycle's keyframe steps and times (seconds from the episode's first recorded row)."""
    steps = dict(zip(KEYFRAME_LABELS, (kf.near_grasp, kf.grasp, kf.near_release, kf.release)))
    return {**{f"{k}_step": v for k, v in steps.items()},
            **{f"{k}_time_s": round(float(obs_time[v]), 4) for k, v in steps.items()}}


def _since_fields(kf: Any, obs_time: np.ndarray) -> dict[str, float]:
    """The time of the output row before each keyframe's: the event happened after it, by the
    keyframe's own row (the rows between were resampled away or dropped as no-motion)."""
    steps = dict(zip(KEYFRAME_LABELS, (kf.near_grasp, kf.grasp, kf.near_release, kf.release)))
    return {f"{k}_since_s": round(float(obs_time[max(v - 1, 0)]), 4) for k, v in steps.items()}


def _passthrough_columns(loaded: _Loaded, options: TeleopOptions, kept: np.ndarray, t: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    take = pa.array(kept)
    # By position, looked up once: table.column_names and table.column(name) cost a pass over
    # every column each, which made 10,000 pass-through columns quadratic.
    position = {name: i for i, name in enumerate(loaded.table.column_names)}
    for p in options.passthrough:
        if p.camera is not None:
            out[p.name] = _camera_passthrough(loaded, options, p, kept, t)
            continue
        if p.source not in position:
            raise EpisodeError(loaded.file, f"no column {p.source} (the other episodes have it); columns found: "
                                            f"{', '.join(loaded.table.column_names)}")
        col = loaded.table.column(position[p.source]).take(take).combine_chunks()
        if not col.type.equals(p.type):
            try:
                col = col.cast(p.type)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise EpisodeError(loaded.file, f"column {p.source} is {col.type}, expected {p.type} ({exc})") from None
        out[p.name] = col
    return out


def _camera_passthrough(loaded: _Loaded, options: TeleopOptions, p: Passthrough, kept: np.ndarray, t: np.ndarray) -> Any:
    cam = p.camera
    if cam.kind == "image":
        col = loaded.table.column(cam.key).take(pa.array(kept)).combine_chunks()
        return col if col.type.equals(IMAGE_TYPE) else col.cast(IMAGE_TYPE)
    return _camera_frames(loaded, options, cam, kept, t, None)


def _camera_frames(loaded: _Loaded, options: TeleopOptions, cam: Camera, kept: np.ndarray, t: np.ndarray,
                   size: int | None) -> list[bytes]:
    """JPEGs of one camera at the kept rows (resized to size x size when size is given)."""
    if options.layout.kind == PLAIN:
        ep = loaded.plain_episode
        if ep.video is None:
            raise EpisodeError(loaded.file, "no video in the episodes file while other episodes have one; add it, or pass --images none")
        return video_frames_by_index(ep.video, kept, size)
    if cam.kind == "image":
        col = loaded.table.column(cam.key).take(pa.array(kept)).combine_chunks()
        data = col.field("bytes").to_pylist()
        if size is None:
            return data
        return [image_bytes_to_jpeg(b, size, loaded.file) for b in data]
    ep = loaded.lerobot_episode
    if "timestamp" not in loaded.table.column_names:
        raise EpisodeError(loaded.file, "no timestamp column to find the video frames by")
    ts = loaded.table.column("timestamp").to_numpy().astype(np.float64)[kept]
    path, times = lerobot.episode_video_times(ep, cam.key, ts)
    if safe_io.exists(path):
        try:
            safe_io.regular_file(path, options.layout.root)
        except safe_io.InputFileError as exc:
            raise EpisodeError(exc.file, f"video {exc.reason}") from None
    fps = options.layout.fps or 30.0
    return video_frames_at(path, times, size, tolerance_s=0.5 / fps + 1e-4)


# --------------------------------------------------------------------------- --llm


def listed_tasks(layout: InputLayout, refs: Sequence[EpisodeRef]) -> set[str]:
    """The distinct tasks of the listed episodes, from the metadata alone (one pass, no data file
    read); an episode without exactly one task is left out (annotating it reports that)."""
    if layout.kind == PLAIN:
        path = find_episodes_file(layout.root)
        st = path.stat() if path else None
        by_key = {k: (ep.task,) for k, ep in _plain_episodes(str(layout.root), (st.st_mtime_ns, st.st_size) if st else (0, 0)).items()}
    elif all(ref.locator for ref in refs):  # listed on the executor: each ref carries its tasks
        return {ref.locator[1][0] for ref in refs if len(ref.locator[1]) == 1}
    else:
        by_key = {lerobot.episode_key(ep.index): ep.tasks for ep in lerobot.episodes(layout)}
    return {tasks[0] for ref in refs if len(tasks := by_key.get(ref.key, ())) == 1}


def read_tasks(options: TeleopOptions, refs: Sequence[EpisodeRef], reader: Any) -> TeleopOptions:
    """Every listed task worded by the --llm reader (task_llm.TaskReader), once per distinct task."""
    from annotate.sources.teleop.task_llm import readings_digest

    readings = reader.read(sorted(listed_tasks(options.layout, refs)))
    return replace(options, task_words=tuple((t, r.words) for t, r in sorted(readings.items())),
                   task_word_fallbacks=tuple((t, r.fallback_reason) for t, r in sorted(readings.items())
                                             if r.fallback_reason),
                   task_reader=f"{reader.name}:answers={readings_digest(readings)}")


# --------------------------------------------------------------------------- the output rate


def with_output_rate(options: TeleopOptions, refs: Sequence[EpisodeRef],
                     scan: Callable[[Callable[[EpisodeRef, Any], Any], Sequence[EpisodeRef], Any], list[Any]] | None = None,
                     tries: int = 3) -> TeleopOptions:
    """The options at the rate the run writes (resample.output_rate: never above the input's).
    Without a declared rate, the rate of the first of the first `tries` episodes that shows one;
    those reads run through `scan` (the run's executor, under the workers' memory limit, as
    gripper_polarity's do) and send back one number each, never a table."""
    declared = options.layout.fps or options.fps_in
    rates: list[float | None] = []
    if declared is None and options.columns.timestamp is not None:
        rates = (scan or in_process)(episode_rate, list(refs[:tries]), options)
    fps = output_rate_detected(options.fps_out, declared, rates)
    return replace(options, fps_out=fps, fps_requested=options.fps_out)


def episode_rate(ref: EpisodeRef, options: TeleopOptions) -> float | None:
    """One episode's recording rate from its timestamps, or None when it shows none or cannot be
    read (a unit of work for the executor: it never raises; the episode's annotation rejects a
    bad one with the reason)."""
    try:
        loaded = _load(ref, options.layout)
        return detect_fps(_role(loaded.table, loaded.file, "timestamp", options.columns.timestamp[1])[:, 0])
    except Exception:  # EpisodeError, TimestampError, MemoryError past the worker's limit
        return None



# --------------------------------------------------------------------------- the pipeline's view


def extra_fields(options: TeleopOptions) -> tuple[pa.Field, ...]:
    fields = tuple(pa.field(p.name, p.type) for p in options.passthrough)
    if options.joints is not None:
        fields += (pa.field(JOINT_POSITIONS, pa.list_(pa.float32(), len(options.joints.joint_names))),)
    return fields


def source_spec(options: TeleopOptions) -> SourceSpec:
    """How the pipeline runs this source with these options."""
    layout = options.layout
    names: dict[str, list[str]] = {"observation.state": STATE_NAMES, "action": ACTION_NAMES, "motion": ["dx", "dy", "dz"]}
    for p in options.passthrough:
        if p.camera is None and layout.names.get(p.source):
            names[p.name] = list(layout.names[p.source])
    if options.joints is not None:
        names[JOINT_POSITIONS] = list(options.joints.joint_names)
    image_shapes = {p.name: p.camera.shape for p in options.passthrough if p.camera is not None}
    with_images = options.camera is not None
    return SourceSpec(
        name=NAME, fps=options.fps_out, robot_type=layout.robot_type,
        dims={"state_dim": len(STATE_NAMES), "action_dim": len(ACTION_NAMES)},
        feature_names=names, episode_fields=EPISODE_FIELDS, annotate=annotate_episode, options=options,
        options_dict=options.as_dict(), with_images=with_images,
        image_size=options.image_size if with_images else None, columns=COLUMNS,
        extra_fields=extra_fields(options), image_shapes=image_shapes,
    )


def check_joint_units(options: TeleopOptions, refs: list[EpisodeRef], tries: int = 3) -> None:
    """A usage error (before any work) when the first readable episode's joints leave the URDF's
    limits: a wrong --joint-units or uninterpretable normalised ranges would otherwise reject
    every episode one by one. At most `tries` episodes are read here (a bad one is rejected
    when annotated)."""
    for ref in refs[:tries]:
        try:
            loaded = _load(ref, options.layout)
            joints.joint_values(loaded.table, loaded.file, options.joints)
        except EpisodeError as exc:
            if "outside the URDF's limits" in exc.reason:
                raise ValueError(f"{exc.file}: {exc.reason}") from None
            continue
        return


class TeleopSource:
    """Teleop recordings on the source contract (annotate.sources.base.Source); unstratified."""

    name = NAME
    columns = COLUMNS
    optional_columns = OPTIONAL_COLUMNS  # written by some runs only (docs/columns.md says when)
    strata = Strata()

    def list_episodes(self, input: Path, settings: Mapping[str, Any], map_items: Any = None) -> Listing:
        """LayoutError (a ValueError) when the input is no known layout."""
        layout, refs, rejects = open_input(input, map_items)
        return Listing(refs, rejects, "episodes", {"layout": layout})

    def make_options(self, listing: Listing, selected: list[EpisodeRef], settings: Mapping[str, Any]) -> TeleopOptions:
        """settings: the column specs under "columns" (timestamp, position, orientation, gripper),
        the rest as make_options takes them. ColumnError (a ValueError) names what to pass."""
        from annotate.sources.teleop import gripper_polarity

        rest = {k: v for k, v in settings.items() if k not in ("columns", "task_reader")}
        options = make_options(listing.facts["layout"], settings["columns"], **rest)
        if settings.get("task_reader") is not None:
            options = read_tasks(options, listing.refs, settings["task_reader"])
        # The gripper's polarity and range, when not given, from the listed episodes (not the
        # --demos subset, so any subset gets the same values and fingerprint), read on the executor.
        if options.joints is not None:
            check_joint_units(options, listing.refs)
        options, note = gripper_polarity.resolve(options, listing.refs, partial(gripper_readings, options=options),
                                                 listing.scan)
        listing.facts["gripper_note"] = note
        return with_output_rate(options, listing.refs, listing.scan)

    def spec(self, options: TeleopOptions) -> SourceSpec:
        return source_spec(options)

    def annotate_episode(self, ref: EpisodeRef, options: TeleopOptions) -> AnnotatedEpisode:
        return annotate_episode(ref, options)

    def stages(self, options: TeleopOptions) -> Sequence[Stage]:
        return ()


SOURCE = TeleopSource()
