"""`annotate libero`: LIBERO demo files -> the paper's LIBERO CoT on every step.

An LLM planner plugs in two ways: as `LiberoOptions.planner` (any `Planner`), or by calling
`replay_episode` (-> its `PlanningInput`), planning however it likes, then `annotated(ep, plan)`.

Per episode: read the demo (either variant) -> find its task's BDDL -> set every stored state
in the task's scene (built once per task per worker) and read the boxes, gripper pixel,
distances and positions -> motion primitives and gripper spans -> a Plan from the planner
(grounded by default; any `Planner` can be passed in) -> segments -> one CoT per step.

Alignment: row t holds the file's frame t and actions[t], as the file pairs them. Every label of
row t (boxes, gripper pixel, distances, motion) is computed from the simulator state frame t was
rendered at, which depends on the layout (see `alignment`): states[t] in OpenVLA's files,
states[t+1] in LIBERO's original release, whose last frame shows the state after the last action
(stepped in the simulator). The layout found is recorded per episode (hyt/libero_alignment) and
counted in the manifest.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from annotate import safe_io
from annotate.episode import AnnotatedEpisode, EpisodeError, EpisodeRef, Segment
from annotate.labels.motion import CLOSE, MotionThresholds
from annotate.labels.objects import bounded_object_list, object_columns
from annotate.labels.objects import feature_names as object_feature_names
from annotate.sources.base import Listing, SourceSpec, Stage
from annotate.sources.libero import alignment, tasks
from annotate.sources.libero.frame_columns import COLUMNS
from annotate.subset import Strata
from annotate.thoughts import libero_cot as cot
from annotate.formats import libero_hdf5 as hdf5
from annotate.plan.grounded import GroundedPlanner
from annotate.sources.libero.orientation import Orientation, orient_boxes, orient_images, orient_points
from annotate.plan.llm.provenance import PROVENANCE_FIELDS, episode_provenance
from annotate.plan.contract import Plan, Planner, PlanningInput, StepEntry
from annotate.labels.primitives import STILL, Primitives, finger_opening, motion_primitives
from annotate.thoughts.templates import task_prompt
from annotate.video import jpeg_bytes

NAME = "libero"
FPS = 20
ROBOT_TYPE = "panda"
STATE_NAMES = ["x", "y", "z", "ax", "ay", "az", "gripper_left", "gripper_right"]  # eef position, axis-angle (base frame), fingers
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
EPISODE_FIELDS = ["source_key", "task_group", "num_objects", "success", "num_subtasks", "source_fingerprint",
                  "suite", "variant", "libero_alignment", *PROVENANCE_FIELDS, "planner"]
COUNTED_FIELDS = ("libero_alignment",)
# --demos: the tasks take equal turns (a task fixes its objects, so no level below it).
STRATA = Strata(("task",))
# Replayed and stored end-effector positions may differ by float noise; beyond this the states
# belong to another model (wrong task or BDDL) and the labels would be wrong.
EE_MISMATCH_M = 0.01
MOVING_KINDS = ("move", "carry")


@dataclass(frozen=True)
class LiberoOptions:
    images: str = "jpeg"  # jpeg | none
    orientation: Orientation = Orientation.openvla
    boxes: str = "segmentation"  # segmentation | projection
    horizon: int = 5
    thresholds: MotionThresholds = MotionThresholds()
    image_size: int = 128  # the input's stored frame size; episodes of another size are rejected
    suite: str | None = None
    planner: Planner = field(default_factory=GroundedPlanner)
    min_box_pixels: int = 1
    # The dataset's object list (dataset_objects): the slots of object_boxes / object_positions.
    objects: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {"images": self.images, "image_orientation": Orientation(self.orientation).value, "boxes": self.boxes,
                "motion_horizon": self.horizon, "close_cm": self.thresholds.close_cm, "axis_cm": self.thresholds.axis_cm,
                "image_size": self.image_size, "suite": self.suite,
                "planner": getattr(self.planner, "name", type(self.planner).__name__),
                "min_box_pixels": self.min_box_pixels, "objects": list(self.objects)}


def dataset_objects(selected: list[EpisodeRef], objects_by_file: Mapping[str, Sequence[str]]) -> tuple[str, ...]:
    """Every object of every task among the selected demos, in the order the tasks first appear
    (each task's movable objects, then its fixtures but the table, as its scene names them).
    `objects_by_file`: each listed file's task objects, as the listing found them (the driver
    opens no HDF5 file again).

    Why one list for the dataset: LeRobot features have one fixed shape, so per-object arrays
    need the same slots on every row; a multi-task dataset gets the union of its tasks' objects.
    """
    names: dict[str, None] = {}
    seen: set[str] = set()
    for ref in selected:
        path = str(ref.path)
        if path not in seen:
            seen.add(path)
            names.update(dict.fromkeys(objects_by_file.get(path, ())))
    return bounded_object_list(names, "the selected LIBERO tasks")


# --------------------------------------------------------------------------- listing


def list_episodes(root: Path, suite: str | None = None,
                  map_items: Any = None) -> tuple[list[EpisodeRef], list[dict[str, str]], dict[str, Any]]:
    """Every demo of every *.hdf5 under `root` (recursively) as cheap refs, listing rejects, and
    facts: how many demos store each image size ("image_sizes"), each file's task objects
    ("objects", by path).

    The driver only walks the folders; opening each file, which decodes its attributes (libhdf5
    reads a 400 MB attribute whole, ~1.3 GB of peak, before anything can refuse it), and resolving
    its task run one file per task on the executor's workers, under their memory limit, when
    `map_items(fn, items)` is given; the results are joined in walk order."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"--input {root} does not exist")
    files = [root] if root.is_file() else sorted(p for p in safe_io.walk_files(root) if p.suffix in (".hdf5", ".h5") and not p.is_dir())
    items = [ListedFile(str(root), str(path), suite) for path in files]
    results = map_items(list_file, items) if map_items is not None else [list_file(item) for item in items]
    refs: list[EpisodeRef] = []
    rejects: list[dict[str, str]] = []
    sizes: dict[str, int] = {}
    objects: dict[str, tuple[str, ...]] = {}
    for (_, path, _), (file_refs, file_rejects, size, scene_objects) in zip(items, results, strict=True):
        refs += file_refs
        rejects += file_rejects
        if size is not None:
            sizes[str(size)] = sizes.get(str(size), 0) + len(file_refs)
        if file_refs:
            objects[path] = scene_objects
    return refs, rejects, {"image_sizes": sizes, "objects": objects}


class ListedFile(NamedTuple):
    """One listing task: a file under the input root (`key` names it when its worker dies)."""

    root: str
    path: str
    suite: str | None

    @property
    def key(self) -> str:
        return self.path


def list_file(item: ListedFile, _ctx: Any = None) -> tuple[list[EpisodeRef], list[dict[str, str]], int | None, tuple[str, ...]]:
    """One file's demos as refs, or its listing reject; the image size its demos store and its
    task's objects (a listing task: may run on a worker)."""
    root, path, suite = Path(item.root), Path(item.path), item.suite
    rel = path.name if root.is_file() else path.relative_to(root).as_posix()
    try:
        if not root.is_file():  # a FIFO would block h5py's open; a symlink may not leave the input
            safe_io.regular_file(path, root)
    except safe_io.InputFileError as exc:
        return [], [{"episode": rel, "file": exc.file, "reason": exc.reason}], None, ()
    try:
        listing = hdf5.open_file(path)
        resolved = tasks.resolve(path, listing.attrs, suite)
    except EpisodeError as exc:
        return [], [{"episode": rel, "file": exc.file, "reason": exc.reason}], None, ()
    sig = hdf5.signature(path)
    refs = [EpisodeRef(NAME, f"{rel}/{demo}", path, f"{sig}-{demo}", (resolved.name,)) for demo in listing.demos]
    return refs, [], listing.image_size, tuple(resolved.task.scene_objects)


# --------------------------------------------------------------------------- replay (per process caches)

_REPLAYERS: dict[tuple[str, int, str, int], Any] = {}


def replayer_for(resolved: tasks.ResolvedTask, size: int, boxes: str, min_pixels: int) -> Any:
    """The worker's replayer for a task (its scene is built once per task per process)."""
    from annotate.sim.libero.replay import BoxMode, Replayer
    from annotate.sim.libero.scene import bddl_key, scene_for

    key = (bddl_key(resolved.bddl_text), size, boxes, min_pixels)
    scene = scene_for(resolved.bddl_text, resolved.bddl_path)
    rep = _REPLAYERS.get(key)
    if rep is None or rep.scene is not scene:  # new, or its scene was evicted and rebuilt
        if len(_REPLAYERS) > 16:  # replayers of evicted scenes hold them alive
            _REPLAYERS.clear()
        rep = Replayer(scene, size, BoxMode(boxes), min_pixels)
        _REPLAYERS[key] = rep
    return rep


# --------------------------------------------------------------------------- planning


def planning_input(resolved: tasks.ResolvedTask, labels: Any, prims: Primitives) -> PlanningInput:
    """What a planner (grounded or LLM) gets about one replayed episode."""
    names = list(labels.names)
    nearest = labels.nearest
    steps = [StepEntry(i, str(prims.text[i]), names[int(nearest[i])]) for i in range(len(nearest))]
    dist = {n: labels.distances[:, k].round(4).tolist() for k, n in enumerate(names)}
    for k, p in enumerate(labels.part_names):
        dist.setdefault(p, labels.part_distances[:, k].round(4).tolist())
    return PlanningInput(
        instruction=resolved.task.language,
        objects=names,
        steps=steps,
        goal=list(resolved.task.goal),
        gripper_events=[(s.start, s.kind) for s in prims.spans],
        gripper_spans=[(s.start, s.stop, s.kind) for s in prims.spans],
        ee_positions=[tuple(map(float, p)) for p in labels.ee_pos.round(5)],
        distances=dist,
        bddl=resolved.bddl_text,
    )


def check_plan(plan: Plan, num_steps: int, file: Path) -> None:
    """The Plan contract's invariants; a planner that breaks them rejects the episode."""
    n = len(plan.subtasks)
    problems = []
    if n < 1 or len(plan.starts) != n or len(plan.reasoning) != n:
        problems.append(f"{n} subtasks, {len(plan.starts)} starts, {len(plan.reasoning)} reasonings")
    elif plan.starts[0] != 0 or any(b <= a for a, b in zip(plan.starts, plan.starts[1:])) or plan.starts[-1] >= num_steps:
        problems.append(f"starts {plan.starts} are not strictly increasing from 0 below {num_steps}")
    if plan.kinds and len(plan.kinds) != n:
        problems.append(f"{len(plan.kinds)} kinds for {n} subtasks")
    if any(not s.strip() for s in plan.subtasks):
        problems.append("an empty subtask")
    if problems:
        raise EpisodeError(file, f"the {plan.source} planner returned an invalid plan: {'; '.join(problems)}")


def infer_kind(text: str) -> str:
    """A subtask kind from its words, for plans that do not give kinds (e.g. an LLM's)."""
    t = text.lower()
    for kind, words in (("pick", ("pick", "grasp", "grab")), ("place", ("place", "put", "drop", "lower")),
                        ("release", ("release", "let go")), ("push", ("push",)), ("turn", ("turn", "rotate")),
                        ("carry", ("carry", "pull", "lift", "bring", "transport")), ("move", ("move", "go", "reach", "approach", "locate", "position"))):
        if any(w in t for w in words):
            return kind
    return "move"


def plan_segments(plan: Plan, num_steps: int) -> list[Segment]:
    kinds = plan.kinds or [infer_kind(s) for s in plan.subtasks]
    stops = list(plan.starts[1:]) + [num_steps]
    return [Segment(start=a, stop=b, kind=k, text=s, moving=k in MOVING_KINDS, label=plan.source)
            for a, b, k, s in zip(plan.starts, stops, kinds, plan.subtasks)]


# --------------------------------------------------------------------------- one episode


@dataclass
class ReplayedEpisode:
    """Everything known about an episode before planning: what an LLM planner is prompted from."""

    ref: EpisodeRef
    variant: str
    resolved: tasks.ResolvedTask
    demo: hdf5.Demo
    alignment: alignment.Alignment
    labels: Any  # annotate.sim.libero.replay.ReplayLabels, of the states the frames show
    primitives: Primitives
    planning: PlanningInput


def replay_episode(ref: EpisodeRef, options: LiberoOptions) -> ReplayedEpisode:
    """Read, check and replay one demo; EpisodeError (file + reason) when it cannot be labelled."""
    path = ref.path
    demo_key = ref.key.rsplit("/", 1)[-1]
    listing = hdf5.open_file(path)
    resolved = tasks.resolve(path, listing.attrs, options.suite)
    with_images = options.images == "jpeg"
    demo = hdf5.read_demo(path, demo_key, images=with_images, image_size=options.image_size if with_images else None)
    if with_images and demo.agentview is not None and demo.agentview.shape[1] != options.image_size:
        raise EpisodeError(path, f"data/{demo_key} stores {demo.agentview.shape[1]} px frames, the run writes "
                                 f"{options.image_size} px (annotate files of one size per --out)")
    if with_images and demo.wrist is None:
        raise EpisodeError(path, f"data/{demo_key} has no obs/eye_in_hand_rgb (use --images none for labels only)")
    try:
        rep = replayer_for(resolved, options.image_size, options.boxes, options.min_box_pixels)
    except Exception as exc:  # LIBERO raises assorted errors for scenes it cannot build
        raise EpisodeError(resolved.bddl_path or path, f"cannot build the LIBERO scene of task {resolved.name}: "
                                                       f"{type(exc).__name__}: {exc}") from None
    from annotate.sim.libero.scene import StateMismatch

    if demo.ee_pos is None:
        raise EpisodeError(path, f"data/{demo_key} has no obs/ee_pos, so whether its frames were recorded before or "
                                 f"after each action cannot be told; add obs/ee_pos (T, 3) from the recording")
    try:
        align = alignment.detect(demo.ee_pos, rep.end_effectors(demo.states), EE_MISMATCH_M)
        if align.kind is None:
            raise EpisodeError(path, f"data/{demo_key}: obs/ee_pos fits neither layout, it is up to {align.describe()}; "
                                     f"the states do not fit task {resolved.name}'s model")
        shown = demo.states
        if align.kind == alignment.OBS_AFTER_ACTION:
            last = rep.scene.step_from(demo.states[-1], demo.actions[-1], demo.actions[:, 6])
            shown = np.concatenate([demo.states[1:], last[None]], axis=0)
        labels = rep.replay(shown)
    except StateMismatch as exc:
        raise EpisodeError(path, f"data/{demo_key}/states do not fit the task's model: {exc}") from None
    gap = np.linalg.norm(demo.ee_pos - labels.ee_pos, axis=1)
    if gap.max() > EE_MISMATCH_M:
        raise EpisodeError(path, f"data/{demo_key} ({align.kind}): obs/ee_pos differs from the replayed states by up to "
                                 f"{gap.max() * 100:.1f} cm at step {int(gap.argmax())} of {len(gap)}; the states do not "
                                 f"fit task {resolved.name}'s model")
    prims = motion_primitives(labels.ee_pos, finger_opening(labels.gripper_qpos), options.horizon, options.thresholds)
    return ReplayedEpisode(ref, listing.variant, resolved, demo, align, labels, prims, planning_input(resolved, labels, prims))


def annotate_episode(ref: EpisodeRef, options: LiberoOptions) -> AnnotatedEpisode:
    ep = replay_episode(ref, options)
    try:
        plan = options.planner.plan(ep.planning)
    except ValueError as exc:
        raise EpisodeError(ref.path, f"{ref.key}: planning failed: {exc}") from None
    return annotated(ep, plan, options)


def annotated(ep: ReplayedEpisode, plan: Plan, options: LiberoOptions) -> AnnotatedEpisode:
    """The dataset rows of a replayed episode under a plan (checked against the Plan contract)."""
    ref = ep.ref
    check_plan(plan, ep.demo.num_steps, ref.path)
    segments = plan_segments(plan, ep.demo.num_steps)
    columns = _columns(ref, options, ep.resolved, ep.demo, ep.labels, ep.primitives, plan, segments)
    demo_key = ref.key.rsplit("/", 1)[-1]
    episode = {
        "source_key": ref.key, "task_group": ep.resolved.name,
        "num_objects": len(ep.resolved.task.scene_objects),
        "success": bool(_success(ref.path, demo_key)), "num_subtasks": len(segments),
        "source_fingerprint": f"{hdf5.signature(ref.path)}:{demo_key}", "suite": ep.resolved.suite or "",
        "variant": ep.variant, "libero_alignment": ep.alignment.kind, **episode_provenance(plan),
        "planner": json.dumps(plan.provenance, sort_keys=True, default=str),
    }
    return AnnotatedEpisode(ref=ref, task=ep.resolved.task.language, columns=columns, segments=segments, episode=episode)


def _success(path: Path, key: str) -> bool:
    import h5py

    with h5py.File(path, "r") as f:
        g = f[f"data/{key}"]
        for name in ("dones", "rewards"):
            if name in g:
                return bool(np.asarray(g[name][()]).any())
    return False


def _columns(ref: EpisodeRef, options: LiberoOptions, resolved: tasks.ResolvedTask, demo: hdf5.Demo, labels: Any,
             prims: Primitives, plan: Plan, segments: list[Segment]) -> dict[str, Any]:
    t = demo.num_steps
    size = options.image_size
    o = Orientation(options.orientation)
    names = list(labels.names)
    starts = np.array([s.start for s in segments])
    seg_of_step = np.searchsorted(starts, np.arange(t), side="right") - 1
    texts = np.array(plan.subtasks, dtype=object)
    kinds = np.array([s.kind for s in segments], dtype=object)
    reasoning = np.array(plan.reasoning, dtype=object)

    boxes = orient_boxes(labels.boxes, size, o)
    pixels = orient_points(np.clip(np.floor(labels.gripper_px), 0, size - 1).astype(np.int32), size, o)
    plan_str = cot.plan_text(plan.subtasks)
    thoughts = np.empty(t, dtype=object)
    for i in range(t):
        vis = labels.visible[i]
        thoughts[i] = cot.compose(plan_str, cot.visible_objects_text(names, boxes[i], vis), str(reasoning[seg_of_step[i]]),
                                  str(texts[seg_of_step[i]]), str(prims.text[i]), pixels[i].tolist())
    state = _state(demo, labels)
    objects = options.objects or tuple(names)  # a caller outside a run: this scene's own objects
    object_cols = object_columns(names, objects, ref.path, t, labels.object_pos, boxes, labels.visible)
    columns: dict[str, Any] = {
        "observation.state": state.astype(np.float32),
        "action": demo.actions.astype(np.float32),
        "timestamp": (np.arange(t) / FPS).astype(np.float32),
        "frame_index": np.arange(t, dtype=np.int64),
        "task_prompt": np.full(t, task_prompt(resolved.task.language), dtype=object),
        "thought": thoughts,
        "subtask": texts[seg_of_step],
        "subtask_index": seg_of_step.astype(np.int64),
        "subtask_kind": kinds[seg_of_step],
        "moving": np.ones(t, dtype=bool),
        "move": np.where(prims.direction == CLOSE, STILL, prims.direction).astype(object),
        "motion": prims.displacement.astype(np.float32),
        "plan": np.full(t, plan_str, dtype=object),
        "visible_objects_json": object_cols["visible_objects_json"],
        "object_boxes": object_cols["object_boxes"],
        "object_visible": object_cols["object_visible"],
        "subtask_reasoning": reasoning[seg_of_step],
        "gripper_pixel": pixels.astype(np.int64),
        "nearest_object": np.array(names, dtype=object)[labels.nearest],
        "motion_primitive": prims.text,
        "object_in_scene": object_cols["object_in_scene"],
        "object_positions": object_cols["object_positions"],
    }
    if options.images == "jpeg":
        assert demo.agentview is not None and demo.wrist is not None
        columns["observation.images.base"] = [jpeg_bytes(np.ascontiguousarray(f)) for f in orient_images(demo.agentview, o)]
        columns["observation.images.wrist"] = [jpeg_bytes(np.ascontiguousarray(f)) for f in orient_images(demo.wrist, o)]
    return columns


def _state(demo: hdf5.Demo, labels: Any) -> np.ndarray:
    """eef position, eef axis-angle, finger joints: the file's when stored, else the replay's."""
    ee = demo.ee_pos if demo.ee_pos is not None else labels.ee_pos
    ori = demo.ee_ori if demo.ee_ori is not None else labels.ee_ori
    grip = demo.gripper_states if demo.gripper_states is not None else labels.gripper_qpos
    return np.concatenate([ee, ori, grip], axis=1)


def source_spec(options: LiberoOptions) -> SourceSpec:
    with_images = options.images == "jpeg"
    return SourceSpec(
        name=NAME, fps=FPS, robot_type=ROBOT_TYPE,
        dims={"state_dim": len(STATE_NAMES), "action_dim": len(ACTION_NAMES), "num_objects": len(options.objects)},
        feature_names={"observation.state": STATE_NAMES, "action": ACTION_NAMES, "motion": ["dx", "dy", "dz"],
                       "gripper_pixel": ["u", "v"], **object_feature_names(options.objects, with_boxes=True)},
        episode_fields=EPISODE_FIELDS, counted_fields=COUNTED_FIELDS, annotate=annotate_episode, options=options, options_dict=options.as_dict(),
        with_images=with_images, image_size=options.image_size if with_images else None, columns=COLUMNS,
        strata=STRATA,
    )


# --------------------------------------------------------------------------- the LLM plan-ahead stage
# Why a pass of its own: each episode needs two dependent LLM calls, so planning one episode at a
# time inside each worker would keep at most `--workers` requests in flight, whatever
# `--llm-concurrency` says. The stage replays every pending episode without rendering (projected
# boxes, no frames: the planning input needs only the end-effector path, the gripper and the
# object distances, which are the same either way), then asks for all plans of a batch together
# through `LLMPlanner.plan_many`, which keeps `--llm-concurrency` requests in flight and caches
# every answer. The labelling pass that follows runs the same planner per episode and finds each
# of its requests in the cache: 0 model calls, and the same plans.


def stages(options: LiberoOptions) -> tuple[Stage, ...]:
    """The LLM plan-ahead pass when the planner is an LLM; nothing for the grounded planner (it
    plans inside each episode's labelling at no cost)."""
    from annotate.plan.llm.planner import LLMPlanner

    if not isinstance(options.planner, LLMPlanner):
        return ()
    # The replay needs no planner: the grounded one keeps the context small and picklable for workers.
    cheap = replace(options, images="none", boxes="projection", planner=GroundedPlanner())
    return (Stage("plan with the LLM", plan_input, cheap, options.planner.plan_many),)


def plan_input(ref: EpisodeRef, cheap: LiberoOptions) -> PlanningInput | None:
    """One episode's planning input from a render-free replay; None when it cannot be replayed
    (its labelling rejects it with the file and the reason)."""
    try:
        return replay_episode(ref, cheap).planning
    except EpisodeError:
        return None


class LiberoSource:
    """LIBERO on the source contract (annotate.sources.base.Source)."""

    name = NAME
    columns = COLUMNS
    strata = STRATA

    def list_episodes(self, input: Path, settings: Mapping[str, Any], map_items: Any = None) -> Listing:
        refs, rejects, facts = list_episodes(input, settings.get("suite"), map_items)
        return Listing(refs, rejects, "LIBERO demo files (*.hdf5)", facts)

    def make_options(self, listing: Listing, selected: list[EpisodeRef], settings: Mapping[str, Any]) -> LiberoOptions:
        """settings: images, orientation, boxes, horizon, thresholds, suite and, with --llm, planner.
        The image size is the one most demos store; the object list the selected tasks'."""
        sizes = listing.facts["image_sizes"]
        if settings["images"] == "jpeg" and not sizes:
            raise ValueError("the demos store no obs/agentview_rgb frames; use --images none for labels only")
        image_size = int(max(sizes, key=lambda s: sizes[s])) if sizes else 128
        planner = {"planner": settings["planner"]} if settings.get("planner") is not None else {}
        return LiberoOptions(images=settings["images"], orientation=settings["orientation"], boxes=settings["boxes"],
                             horizon=settings["horizon"], thresholds=settings["thresholds"], image_size=image_size,
                             suite=settings.get("suite"), objects=dataset_objects(selected, listing.facts["objects"]),
                             **planner)

    def spec(self, options: LiberoOptions) -> SourceSpec:
        return source_spec(options)

    def annotate_episode(self, ref: EpisodeRef, options: LiberoOptions) -> AnnotatedEpisode:
        return annotate_episode(ref, options)

    def stages(self, options: LiberoOptions) -> Sequence[Stage]:
        return stages(options)


SOURCE = LiberoSource()
