"""`annotate clevrskills`: native ClevrSkills demos -> HyT thoughts per step.

Alignment, kept everywhere: row t of the output pairs observation t (ee_pose[t], vacuum flags[t],
video frame t) with action t and trace entry t. Observation T, after the last action, is not a
row; it is the end point of the last subtask for the motion labels.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from annotate import safe_io
from annotate.episode import AnnotatedEpisode, EpisodeError, EpisodeRef
from annotate.labels.motion import MotionThresholds
from annotate.labels.objects import feature_names as object_feature_names
from annotate.formats import clevrskills as native
from annotate.sources.clevrskills.objects import object_columns, video_size
from annotate.sources.base import Listing, SourceSpec, Stage
from annotate.sources.clevrskills.frame_columns import COLUMNS
from annotate.sources.clevrskills.robot import CLEVRSKILLS_ROBOT
from annotate.sources.clevrskills.oracle import oracle_segments, resolve_placeholders
from annotate.subset import Strata
from annotate.thoughts.templates import render, step_labels, task_prompt
from annotate.video import decode_frames, jpeg_bytes

NAME = "clevrskills"
FPS = 20
STATE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz", "vacuum_on", "vacuum_grasping"]
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "vacuum"]
EPISODE_FIELDS = ["source_key", "task_group", "num_objects", "success", "num_subtasks", "source_fingerprint", "prompt"]

# --demos: task groups take equal turns, and within a group 2 / 3 / 4 objects take 1:2:1 (the paper).
STRATA = Strata(("task_group", "num_objects"), ({}, native.PAPER_OBJECT_WEIGHTS))
_NEXT_TO = re.compile(r"\b(left of|right of|in front of|behind|next to)\b", re.I)


@dataclass(frozen=True)
class ClevrSkillsOptions:
    images: str = "jpeg"  # jpeg | none
    image_size: int = 224
    thresholds: MotionThresholds = MotionThresholds()
    # The dataset's object list (objects.dataset_objects): the slots of object_positions / object_boxes.
    objects: tuple[str, ...] = ()
    # Who made the demos (robot.robot_type of the selection); read from the input, so not an option.
    robot_type: str = CLEVRSKILLS_ROBOT

    def as_dict(self) -> dict[str, Any]:
        return {"images": self.images, "image_size": self.image_size,
                "close_cm": self.thresholds.close_cm, "axis_cm": self.thresholds.axis_cm, "objects": list(self.objects)}


def task_group(rel_parts: tuple[str, ...], prompt: str) -> str:
    """The task group from the folder names under the input root, else from the prompt."""
    for part in rel_parts:
        norm = re.sub(r"[^a-z]", "", part.lower())
        for group, aliases in native.GROUP_ALIASES.items():
            if any(norm.startswith(a) for a in aliases):
                return group
    if prompt.lower().startswith("stack"):
        return "stack-tower"
    if _NEXT_TO.search(prompt):
        return "place-next-to"
    if re.search(r"\bon\b", prompt):
        return "place-on-top"
    return "other"


LIST_PART = 2000  # episode folders one listing task checks (on the executor when there is one)


def list_episodes(root: Path, map_items: Any = None) -> tuple[list[EpisodeRef], list[dict[str, str]]]:
    """Every `traj_*` folder under `root` (recursively), as cheap refs, plus listing rejects.

    An episode whose files are not regular files inside `root` (a FIFO, a device, a symlink that
    leaves the input) is rejected here, before anything opens them (opening a FIFO blocks).
    The driver only walks the folders; reading and checking each episode's info.json, the work
    that grows with the episodes, runs in parts of LIST_PART folders, on the executor's workers
    when `map_items(fn, items)` is given, the parts' results joined in walk order."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--input {root} is not a folder")
    if root.name.startswith("traj_") and safe_io.exists(root / native.INFO):
        # one episode folder given as --input: that episode, keyed by its own name
        refs: list[EpisodeRef] = []
        rejects: list[dict[str, str]] = []
        _add(root, root, root.name, refs, rejects)
        return refs, rejects
    keys: list[str] = []
    for dirpath, dirnames, _ in safe_io.walk(root):  # no recursion: 1,500 nested folders list fine
        dirnames.sort()
        keys += [(Path(dirpath) / d).relative_to(root).as_posix() for d in dirnames if d.startswith("traj_")]
        dirnames[:] = [d for d in dirnames if not d.startswith("traj_") and not d.startswith(".")]
    parts = [(str(root), tuple(keys[i:i + LIST_PART])) for i in range(0, len(keys), LIST_PART)]
    results = map_items(list_part, parts) if map_items is not None else [list_part(p) for p in parts]
    return [r for refs, _ in results for r in refs], [r for _, rejects in results for r in rejects]


def list_part(part: tuple[str, tuple[str, ...]], _ctx: Any = None) -> tuple[list[EpisodeRef], list[dict[str, str]]]:
    """Check the episode folders `part` names (a listing task: may run on a worker)."""
    root = Path(part[0])
    refs: list[EpisodeRef] = []
    rejects: list[dict[str, str]] = []
    for key in part[1]:
        _add(root, root / key, key, refs, rejects)
    return refs, rejects


def _add(root: Path, folder: Path, key: str, refs: list[EpisodeRef], rejects: list[dict[str, str]]) -> None:
    """The ref of one episode folder, or its listing reject."""
    try:
        _check_files(root, folder)
        info = safe_io.load_json(folder / native.INFO, root)
        prompts = safe_io.field(info, "prompts", list, folder / native.INFO)
        if not prompts or not isinstance(prompts[0], str):
            raise EpisodeError(folder / native.INFO, "field 'prompts' must be a non-empty list of strings")
        textures = safe_io.field(info, "textures", dict, folder / native.INFO)
    except (EpisodeError, safe_io.InputFileError) as exc:
        rejects.append({"episode": key, "file": exc.file, "reason": exc.reason})
        return
    group = task_group(tuple(Path(key).parts[:-1]), resolve_placeholders(prompts[0]))
    refs.append(EpisodeRef(NAME, key, folder, native.signature(folder), (group, len(textures))))


def _check_files(root: Path, folder: Path) -> None:
    """The episode folder and each file annotation reads are inside `root` and regular files;
    a missing one is left for the reader to report."""
    safe_io.inside(root, folder)
    for rel in (*native.REQUIRED, native.BASE_VIDEO):
        path = folder / rel
        if safe_io.exists(path):
            safe_io.regular_file(path, root)


def _gripper_texts(vacuum_on: np.ndarray, grasping: np.ndarray, cups: np.ndarray) -> np.ndarray:
    """The gripper sentence per observation, rendered once per distinct state."""
    code = vacuum_on.astype(np.int8) * 4 + grasping.astype(np.int8) * 2 + (cups > 0).astype(np.int8)
    table = np.array([render("clevrskills/gripper.j2", suction_on=bool(c & 4), grasping=bool(c & 2), cups=int(c & 1))
                      for c in range(8)], dtype=object)
    return table[code]


def annotate_episode(ref: EpisodeRef, options: ClevrSkillsOptions) -> AnnotatedEpisode:
    folder = ref.path
    ep = native.read_episode(folder)
    t = ep.num_steps
    if not ep.success.any():
        raise EpisodeError(folder / native.SUCCESS, "the demonstration never succeeds (success.npy is all false)")
    prompt_raw = ep.info["prompts"][0]
    task = resolve_placeholders(prompt_raw, ep.info.get("textures")).strip()
    segments = oracle_segments(ep.trace, folder / native.TRACE)
    labels = step_labels(segments, ep.ee_pose[:, :3], options.thresholds)
    state = np.concatenate(
        [ep.ee_pose[:t], ep.vacuum_on[:t, None], ep.vacuum_grasping[:t, None]], axis=1
    ).astype(np.float32)
    columns: dict[str, Any] = {
        "observation.state": state,
        "action": ep.actions.astype(np.float32),
        "timestamp": (np.arange(t) / FPS).astype(np.float32),
        "frame_index": np.arange(t, dtype=np.int64),
        "task_prompt": np.full(t, task_prompt(task), dtype=object),
        **labels,
        "gripper_text": _gripper_texts(ep.vacuum_on[:t], ep.vacuum_grasping[:t], ep.vacuum_ready[:t].sum(axis=1)),
        "subtask_solver": np.array([s.label for s in segments], dtype=object)[labels["subtask_index"]],
    }
    if options.images == "jpeg":
        columns["observation.images.base"] = _base_frames(folder, t, options.image_size)
    columns.update(object_columns(folder, ep.info, t, video_size(folder / native.BASE_VIDEO),
                                  options.image_size if options.images == "jpeg" else None, options.objects))
    episode = {
        "source_key": ref.key,
        "task_group": ref.stratum[0],
        "num_objects": ref.stratum[1],
        "success": bool(ep.success[-1]),
        "num_subtasks": len(segments),
        "source_fingerprint": native.fingerprint(folder),
        "prompt": prompt_raw,
    }
    return AnnotatedEpisode(ref=ref, task=task, columns=columns, segments=segments, episode=episode)


def _base_frames(folder: Path, num_steps: int, size: int) -> list[bytes]:
    """JPEGs of the base camera for observations 0..T-1 (the video holds T+1 frames)."""
    path = folder / native.BASE_VIDEO
    if not path.exists():
        raise EpisodeError(path, "missing file (needed for --images jpeg; use --images none for labels only)")
    frames: list[bytes] = []
    try:
        for rgb in decode_frames(path, size):
            if len(frames) == num_steps:
                break
            frames.append(jpeg_bytes(rgb))
    except Exception as exc:  # PyAV raises a family of FFmpeg errors; all mean a broken video
        raise EpisodeError(path, f"cannot decode video ({type(exc).__name__}: {exc})") from None
    if len(frames) < num_steps:
        raise EpisodeError(path, f"has {len(frames)} frames, expected at least T = {num_steps} (T+1 observations)")
    return frames


def source_spec(options: ClevrSkillsOptions) -> SourceSpec:
    """How the pipeline runs this source with these options."""
    with_images = options.images == "jpeg"
    return SourceSpec(
        name=NAME, fps=FPS, robot_type=options.robot_type,
        dims={"state_dim": len(STATE_NAMES), "action_dim": len(ACTION_NAMES), "num_objects": len(options.objects)},
        feature_names={"observation.state": STATE_NAMES, "action": ACTION_NAMES, "motion": ["dx", "dy", "dz"],
                       **object_feature_names(options.objects, with_boxes=with_images)},
        episode_fields=EPISODE_FIELDS, annotate=annotate_episode, options=options,
        options_dict=options.as_dict(), with_images=with_images,
        image_size=options.image_size if with_images else None, columns=COLUMNS, strata=STRATA,
    )


class ClevrSkillsSource:
    """ClevrSkills on the source contract (annotate.sources.base.Source)."""

    name = NAME
    columns = COLUMNS
    strata = STRATA

    def list_episodes(self, input: Path, settings: Mapping[str, Any], map_items: Any = None) -> Listing:
        refs, rejects = list_episodes(input, map_items)
        return Listing(refs, rejects, "traj_* episode folders")

    def make_options(self, listing: Listing, selected: list[EpisodeRef], settings: Mapping[str, Any]) -> ClevrSkillsOptions:
        """settings: images, image_size, thresholds. The object list and the robot are the selected
        demos', read where the episodes run (`listing.scan`)."""
        from annotate.sources.clevrskills.objects import dataset_objects
        from annotate.sources.clevrskills.robot import robot_type

        return ClevrSkillsOptions(images=settings["images"], image_size=settings["image_size"],
                                  thresholds=settings["thresholds"], objects=dataset_objects(selected, listing.scan),
                                  robot_type=robot_type(selected, listing.scan))

    def spec(self, options: ClevrSkillsOptions) -> SourceSpec:
        return source_spec(options)

    def annotate_episode(self, ref: EpisodeRef, options: ClevrSkillsOptions) -> AnnotatedEpisode:
        return annotate_episode(ref, options)

    def stages(self, options: ClevrSkillsOptions) -> Sequence[Stage]:
        return ()


SOURCE = ClevrSkillsSource()
