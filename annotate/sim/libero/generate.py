"""Scripted LIBERO demos written as LIBERO demo files, with their phases as ground truth.

For each requested demo the task's i-th benchmark initial state is loaded, the scene settles
for a few no-op steps (not recorded), and the waypoint policy runs while every step is recorded
in the layout of the variant asked for, so that the annotation is tested on the layouts found in
the wild:

- original: as LIBERO's `scripts/create_dataset.py` made the released files. `states[t]` is the
  flattened state BEFORE action t, but every `obs/*` entry (frames, ee_pos, ee_ori, gripper and
  joint states) and `robot_states` is what the simulator shows right after `env.step(action t)`,
  and the first `CAP_INDEX` = 5 steps are dropped; `init_state` is the first kept state.
- openvla: as OpenVLA's regeneration: the observation before each action, no-op steps removed.

Only demos that end in the task's success predicate are kept.

Beside `<task>_demo.hdf5` goes `<task>_demo.phases.json`: per demo, the scripted phases and
the subtasks they belong to (step indices in the file's own steps, after the dropped steps),
and the simulator truth of every stored frame, recorded live at the instant the frame was
rendered (the segmentation boxes of the live scene and the gripper pixel by robosuite's own
projection), against which annotation quality is scored.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from annotate.shards.dataset import atomic_write_json
from annotate.sim.libero.labels import mask_boxes
from annotate.sim.libero.policy import PoseController, Rollout, run_script, script_for
from annotate.rotations import quaternion_xyzw, rotation_vector
from annotate.sim.libero.render import Renderer
from annotate.sim.libero.scene import AGENTVIEW, WRIST, LiberoScene, scene_for
from annotate.formats import libero_hdf5 as hdf5
from annotate.formats.libero_hdf5 import OBS_AFTER_ACTION, OBS_BEFORE_ACTION
from annotate.formats.bddl import parse_task

PHASES_FORMAT = "hyt-annotate/libero-scripted-phases/1"
SETTLE_STEPS = 10
CAP_INDEX = 5  # leading steps LIBERO's create_dataset.py drops ("the force sensor is not stable")


@dataclass(frozen=True)
class GenerateOptions:
    suite: str
    task: int
    demos: int
    out: Path
    variant: str = hdf5.ORIGINAL  # original (128 px, attrs) | openvla (256 px, no-ops removed, no attrs)
    image_size: int | None = None  # default: 128 original, 256 openvla
    max_attempts: int | None = None  # initial states tried; default 3 x demos
    first_init: int = 0

    @property
    def size(self) -> int:
        return self.image_size or (128 if self.variant == hdf5.ORIGINAL else 256)


@dataclass
class GeneratedDemo:
    record: hdf5.DemoRecord
    phases: list[dict[str, Any]]
    subtasks: list[dict[str, Any]]
    truth: dict[str, Any]
    init_index: int
    rollout_steps: int


@dataclass
class GenerateReport:
    file: Path
    phases_file: Path
    kept: int
    attempts: int
    failed_inits: list[int] = field(default_factory=list)
    seconds: float = 0.0
    steps: int = 0


def benchmark_task(suite: str, index: int) -> tuple[str, Path, np.ndarray]:
    """(task name, BDDL path, initial states) of a benchmark suite's index-th task."""
    from annotate.sim.libero import gl

    gl.configure()
    from libero.libero import benchmark, get_libero_path

    suites = benchmark.get_benchmark_dict()
    if suite.lower() not in suites:
        raise ValueError(f"unknown suite {suite!r}; LIBERO has {', '.join(sorted(suites))}")
    bench = suites[suite.lower()]()
    if not 0 <= index < bench.n_tasks:
        raise ValueError(f"--task {index} is out of range: {suite} has tasks 0..{bench.n_tasks - 1}")
    task = bench.get_task(index)
    path = Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file
    return task.name, path, bench.get_task_init_states(index)


def _is_noop(action: np.ndarray, previous: np.ndarray | None) -> bool:
    """OpenVLA's rule: no arm motion and the same gripper command as the step before."""
    return previous is not None and float(np.linalg.norm(action[:-1])) < 1e-4 and action[-1] == previous[-1]


def _robosuite_pixel(scene: LiberoScene, point: np.ndarray, size: int) -> list[int]:
    """The gripper pixel by robosuite's own camera utilities: (row, col) in the upright frame."""
    from robosuite.utils.camera_utils import get_camera_transform_matrix, project_points_from_world_to_camera

    m = get_camera_transform_matrix(scene.sim, AGENTVIEW, size, size)
    return [int(v) for v in project_points_from_world_to_camera(point[None], m, size, size)[0]]


def rollout_demo(scene: LiberoScene, init_state: np.ndarray, size: int, variant: str) -> tuple[GeneratedDemo | None, Rollout]:
    """Run the script from one initial state; the recorded demo if the task succeeded."""
    task = parse_task(scene.bddl_path.read_text())
    scene.env.set_init_state(init_state)
    settle = np.zeros(7)
    settle[6] = -1.0
    for _ in range(SETTLE_STEPS):
        scene.env.step(settle)
    agent = Renderer(scene, AGENTVIEW, size)
    wrist = Renderer(scene, WRIST, size)
    rec: dict[str, list[Any]] = {k: [] for k in ("actions", "states", "ee_pos", "ee_ori", "grip", "joints", "quat",
                                                 "agent", "wrist", "boxes", "visible", "pixel")}
    joint_adr = [scene.model.jnt_qposadr[scene.sim.model.joint_name2id(f"robot0_joint{i}")] for i in range(1, 8)]

    def observe(skip: bool) -> None:
        """What LIBERO's obs holds now: proprioception, both cameras, and the truth of the frame."""
        rot = np.array(scene.data.site_xmat[scene.grip_site]).reshape(3, 3)
        ee = scene.ee_pos()
        rec["ee_pos"].append(ee)
        rec["ee_ori"].append(rotation_vector(rot))
        rec["grip"].append(scene.gripper_qpos())
        rec["joints"].append(np.array(scene.data.qpos[joint_adr]))
        rec["quat"].append(quaternion_xyzw(rot))
        if skip:  # a no-op step OpenVLA's regeneration removes: nothing of it is written
            for k in ("agent", "wrist", "boxes", "visible", "pixel"):
                rec[k].append(None)
            return
        rec["agent"].append(agent.rgb())
        rec["wrist"].append(wrist.rgb())
        boxes, visible = mask_boxes(agent.geom_ids(), scene.objects)
        rec["boxes"].append(boxes)
        rec["visible"].append(visible)
        rec["pixel"].append(_robosuite_pixel(scene, ee, size))

    def before_step(action: np.ndarray) -> None:
        dropped = variant == hdf5.OPENVLA and _is_noop(action, rec["actions"][-1] if rec["actions"] else None)
        rec["actions"].append(action.copy())
        rec["states"].append(scene.flat_state())
        if variant == hdf5.OPENVLA:
            observe(dropped)

    def after_step(action: np.ndarray) -> None:  # the obs env.step returned, without another forward
        observe(False)

    script = script_for(scene, task)
    rollout = run_script(scene, script, before_step, PoseController(scene),
                         after_step if variant == hdf5.ORIGINAL else None)
    for _ in range(5):  # let a released object come to rest before judging success
        scene.env.step(settle)
    if not scene.check_success():
        return None, rollout

    actions = np.array(rec["actions"])
    keep = np.ones(len(actions), dtype=bool)
    if variant == hdf5.ORIGINAL:
        keep[:CAP_INDEX] = False
    else:
        for i in range(1, len(actions)):
            keep[i] = not _is_noop(actions[i], actions[i - 1])
    new_index = np.cumsum(keep) - 1  # kept position of each rollout step
    idx = np.flatnonzero(keep)
    t = len(idx)

    def kept_start(step: int) -> int:
        later = idx[idx >= step]
        return int(new_index[later[0]]) if len(later) else t

    phases = [{"name": p.name, "subtask": p.subtask, "start": kept_start(p.start), "stop": kept_start(p.stop)}
              for p in rollout.phases]
    subtasks = []
    for i, s in enumerate(script.subtasks):
        first = min(p["start"] for p in phases if p["subtask"] == i)
        subtasks.append({"text": s.text, "kind": s.kind, "start": first})
    ee = np.array(rec["ee_pos"])[idx]
    grip = np.array(rec["grip"])[idx]
    quat = np.array(rec["quat"])[idx]
    rewards = np.zeros(t, dtype=np.uint8)
    rewards[-1] = 1
    states = np.array(rec["states"])[idx]
    record_ = hdf5.DemoRecord(
        actions=actions[idx], states=states,
        robot_states=np.concatenate([grip, ee, quat], axis=1), ee_pos=ee, ee_ori=np.array(rec["ee_ori"])[idx],
        gripper_states=grip, joint_states=np.array(rec["joints"])[idx],
        agentview=np.stack([rec["agent"][i] for i in idx]), wrist=np.stack([rec["wrist"][i] for i in idx]),
        rewards=rewards, dones=rewards.copy(), model_file=scene.sim.model.get_xml(), init_state=states[0],
    )
    truth = {
        "objects": list(scene.objects.names),
        "frame": "raw",
        "frames_show": OBS_AFTER_ACTION if variant == hdf5.ORIGINAL else OBS_BEFORE_ACTION,
        "boxes": np.stack([rec["boxes"][i] for i in idx]).tolist(),
        "visible": np.stack([rec["visible"][i] for i in idx]).astype(int).tolist(),
        "gripper_pixel_robosuite": [rec["pixel"][i] for i in idx],
        "gripper_pixel_frame": "upright (row, col), robosuite.utils.camera_utils.project_points_from_world_to_camera",
    }
    return GeneratedDemo(record_, phases, subtasks, truth, -1, rollout.steps), rollout


def data_attrs(scene: LiberoScene, suite: str, name: str, bddl_path: Path, size: int) -> dict[str, Any]:
    """The original release's data.attrs for a task."""
    task = parse_task(bddl_path.read_text())
    problem = task.problem or "LIBERO_Tabletop_Manipulation"
    problem_info = {"problem_name": problem.lower(), "domain_name": "robosuite", "language_instruction": task.language}
    bddl_name = f"libero/libero/bddl_files/{suite}/{bddl_path.name}"
    env_args = {"type": 1, "env_name": problem, "problem_name": problem.lower(), "bddl_file": bddl_name,
                "env_kwargs": {"robots": ["Panda"], "controller_configs": {"type": "OSC_POSE"}, "camera_heights": size,
                               "camera_widths": size, "camera_names": [AGENTVIEW, WRIST], "control_freq": 20}}
    return {"env_name": problem, "problem_info": json.dumps(problem_info), "env_args": json.dumps(env_args),
            "bddl_file_name": bddl_name, "bddl_file_content": bddl_path.read_text(), "macros_image_convention": "opengl"}


def generate(options: GenerateOptions, progress: Callable[[int, int, bool], None] | None = None) -> GenerateReport:
    """Generate `options.demos` successful demos of one task into `options.out`."""
    if options.variant not in (hdf5.ORIGINAL, hdf5.OPENVLA):
        raise ValueError(f"--variant must be {hdf5.ORIGINAL} or {hdf5.OPENVLA}")
    start = time.perf_counter()
    name, bddl_path, inits = benchmark_task(options.suite, options.task)
    scene = scene_for(bddl_path.read_text(), bddl_path)
    attempts_allowed = options.max_attempts or 3 * options.demos
    demos: list[GeneratedDemo] = []
    failed: list[int] = []
    attempts = 0
    steps = 0
    i = options.first_init
    while len(demos) < options.demos and attempts < attempts_allowed:
        init_index = i % len(inits)
        demo, rollout = rollout_demo(scene, inits[init_index], options.size, options.variant)
        attempts += 1
        steps += rollout.steps
        if demo is None:
            failed.append(init_index)
        else:
            demo.init_index = init_index
            demos.append(demo)
        if progress is not None:
            progress(attempts, len(demos), demo is not None)
        i += 1
    out = Path(options.out)
    file = out / f"{name}_demo.hdf5"
    phases_file = out / f"{name}_demo.phases.json"
    if demos:
        attrs = data_attrs(scene, options.suite, name, bddl_path, options.size) if options.variant == hdf5.ORIGINAL else None
        hdf5.write_file(file, [d.record for d in demos], options.variant, attrs)
        atomic_write_json(phases_file, {
            "format": PHASES_FORMAT, "suite": options.suite, "task_index": options.task, "task": name,
            "variant": options.variant, "image_size": options.size,
            "demos": {f"demo_{k}": {"init_index": d.init_index, "length": int(d.record.actions.shape[0]),
                                    "rollout_steps": d.rollout_steps, "subtasks": d.subtasks, "phases": d.phases,
                                    "truth": d.truth}
                      for k, d in enumerate(demos)},
        })
    return GenerateReport(file, phases_file, len(demos), attempts, failed, time.perf_counter() - start, steps)


def generate_task(options: GenerateOptions, _ctx: Any = None) -> GenerateReport:
    """The whole attempt loop as one executor task (`annotate libero generate --executor ray`): the
    same demos as inline, no speed-up yet (follow-up: one task per initial state)."""
    return generate(options)
