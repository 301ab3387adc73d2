"""A waypoint policy for LIBERO tasks, with the phases it goes through as ground truth.

The policy drives the OSC_POSE controller LIBERO demos are recorded with: a proportional step
toward the current waypoint (translation in units of the controller's 5 cm per action),
holding the starting gripper orientation, and the gripper command (-1 open, +1 close). Each
waypoint belongs to a named phase (approach, descend, close, lift, ...) and each phase to one
subtask of the task's plan, so a finished rollout says exactly at which step every subtask
began: the ground truth the labels are scored against.

Scripts exist for the goal predicates of LIBERO's pick-and-place tasks, On / In (pick the
object, carry it over the target, lower, release), and for a stove's knob (TurnOn / TurnOff: grasp its ridge above the hinge, twist the hand).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from annotate.sim.libero.camera import box_corners
from annotate.rotations import rotation_vector
from annotate.sim.libero.scene import LiberoScene
from annotate.plan import phrasing
from annotate.formats.bddl import Task, resolve_region

OPEN, CLOSE = -1.0, 1.0
POS_SCALE = 0.05  # metres per unit action (OSC_POSE output_max)
ROT_SCALE = 0.5  # radians per unit action
GRIPPER_STILL = 5e-4  # metres of finger opening per step under which the fingers count as still


class ScriptError(ValueError):
    """The task has a goal the scripted policy cannot perform."""


@dataclass(frozen=True)
class Waypoint:
    """Reach `target` (evaluated when the waypoint starts) with the gripper commanded `grip`.

    kind "reach" ends within `tol` metres; kind "grip" holds still until the fingers stop
    moving (the gripper has closed on something or is fully open).
    """

    phase: str
    subtask: int
    kind: str  # reach | grip
    grip: float
    target: Callable[[], np.ndarray] | None = None
    tol: float = 0.01
    max_steps: int = 120
    yaw: float = 0.0  # radians about world z relative to the starting hand orientation


@dataclass
class PlannedSubtask:
    text: str
    kind: str


@dataclass
class Script:
    subtasks: list[PlannedSubtask]
    waypoints: list[Waypoint]


@dataclass
class PhaseRecord:
    name: str
    subtask: int
    start: int
    stop: int


@dataclass
class Rollout:
    phases: list[PhaseRecord] = field(default_factory=list)
    steps: int = 0
    completed: bool = False
    digest: str = ""  # of every action and state the rollout took (set by the recorder), failed or not


class PoseController:
    """Proportional OSC_POSE actions toward a position, holding one orientation."""

    def __init__(self, scene: LiberoScene, gain: float = 3.0) -> None:
        self.scene = scene
        self.gain = gain
        self.orientation = self._rotation()

    def _rotation(self) -> np.ndarray:
        return np.array(self.scene.data.site_xmat[self.scene.grip_site]).reshape(3, 3)

    def orientation_error(self, yaw: float = 0.0) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rotation_vector(turn @ self.orientation @ self._rotation().T)

    def action(self, target: np.ndarray | None, grip: float, yaw: float = 0.0) -> np.ndarray:
        a = np.zeros(7)
        if target is not None:
            a[:3] = np.clip(self.gain * (target - self.scene.ee_pos()) / POS_SCALE, -1.0, 1.0)
            a[3:6] = np.clip(2.0 * self.orientation_error(yaw) / ROT_SCALE, -1.0, 1.0)
        a[6] = grip
        return a


def world_box(scene: LiberoScene, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-axis-aligned (low, high) corners around a set of geoms' boxes."""
    aabb = np.asarray(scene.model.geom_aabb).reshape(-1, 6)[geoms]
    rot = np.asarray(scene.data.geom_xmat)[geoms].reshape(-1, 3, 3)
    centers = np.asarray(scene.data.geom_xpos)[geoms] + np.einsum("nij,nj->ni", rot, aabb[:, :3])
    corners = box_corners(centers, rot, aabb[:, 3:]).reshape(-1, 3)
    return corners.min(axis=0), corners.max(axis=0)


def _object_index(scene: LiberoScene, name: str) -> int:
    try:
        return scene.objects.names.index(name)
    except ValueError:
        raise ScriptError(f"{name} is not an object of the scene") from None


def pick_and_place(scene: LiberoScene, task: Task, obj: str, target: str, relation: str, first: int = 0) -> Script:
    """On/In(obj, target): rim or body grasp from above, carry over the target, lower, release."""
    k = _object_index(scene, obj)
    owner, _ = resolve_region(task, target)  # a region (top_side, cook_region) is placed on its owner
    t = _object_index(scene, owner)
    geoms_obj = scene.objects.visual_geoms[k]
    state: dict[str, np.ndarray] = {}

    def grasp_point() -> np.ndarray:
        lo, hi = world_box(scene, geoms_obj)
        center = (lo + hi) / 2.0
        half_y = (hi[1] - lo[1]) / 2.0
        # Fingers close along world y: a wide object is taken by its rim on the side facing +y,
        # a narrow one across its body.
        offset = np.array([0.0, max(half_y - 0.012, 0.0) if half_y > 0.035 else 0.0, 0.0])
        depth = 0.025 if half_y > 0.035 else min(0.03, (hi[2] - lo[2]) / 2.0)
        state["offset"] = offset
        state["bottom_to_grasp"] = np.array([0.0, 0.0, hi[2] - depth - lo[2]])
        return np.array([center[0], center[1], hi[2] - depth]) + offset

    def place_point() -> np.ndarray:
        lo, hi = world_box(scene, scene.objects.visual_geoms[t])
        center = (lo + hi) / 2.0
        top = hi[2] if relation == "On" else lo[2] + 0.02
        return np.array([center[0], center[1], top + 0.01]) + state["offset"] + state["bottom_to_grasp"]

    def above(point: Callable[[], np.ndarray], dz: float) -> Callable[[], np.ndarray]:
        return lambda: point() + np.array([0.0, 0.0, dz])

    def here_up(dz: float) -> Callable[[], np.ndarray]:
        return lambda: scene.ee_pos() + np.array([0.0, 0.0, dz])

    def remembered(name: str, fn: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
        def f() -> np.ndarray:
            state[name] = fn()
            return state[name]
        return f

    subtasks = [PlannedSubtask(text, kind) for text, kind in phrasing.pick_and_place(task, obj, target, relation)]
    s0 = first
    waypoints = [
        Waypoint("approach", s0, "reach", OPEN, above(remembered("grasp", grasp_point), 0.10)),
        Waypoint("descend", s0 + 1, "reach", OPEN, lambda: state["grasp"], tol=0.006),
        Waypoint("close", s0 + 1, "grip", CLOSE),
        Waypoint("lift", s0 + 2, "reach", CLOSE, lambda: state["grasp"] + np.array([0.0, 0.0, 0.15])),
        Waypoint("carry", s0 + 2, "reach", CLOSE, above(remembered("place", place_point), 0.10)),
        Waypoint("lower", s0 + 3, "reach", CLOSE, lambda: state["place"], tol=0.008),
        Waypoint("open", s0 + 3, "grip", OPEN),
        Waypoint("retreat", s0 + 3, "reach", OPEN, here_up(0.10)),
    ]
    return Script(subtasks, waypoints)


def _hinge(scene: LiberoScene, body_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(world position, world axis) of the hinge joint that moves a body."""
    model = scene.model
    body = scene.sim.model.body_name2id(body_name)
    joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body]
    if not joints:
        raise ScriptError(f"{body_name} has no joint to turn")
    j = joints[0]
    return np.array(scene.data.xanchor[j]), np.array(scene.data.xaxis[j])


def turn_knob(scene: LiberoScene, task: Task, fixture: str, on: bool, first: int = 0) -> Script:
    """TurnOn/TurnOff(stove): grasp the knob's ridge right above its hinge and twist the hand
    about the (vertical) hinge axis, counter-clockwise to turn on."""
    part = next((p for p in scene.objects.parts if p.startswith(fixture + "_") and ("button" in p or "knob" in p)), None)
    if part is None:
        raise ScriptError(f"{fixture} has no knob or button to turn")
    lo, _ = world_box(scene, scene.objects.parts[part])
    anchor, axis = _hinge(scene, part)
    if abs(axis[2]) < 0.9:
        raise ScriptError(f"the knob of {fixture} does not turn about a vertical axis")
    sign = (1.0 if on else -1.0) * np.sign(axis[2])
    grasp = np.array([anchor[0], anchor[1], lo[2] + 0.03])
    subtasks = [PlannedSubtask(text, kind) for text, kind in phrasing.turn(task, fixture, on)]
    waypoints = [
        Waypoint("approach", first, "reach", OPEN, lambda: grasp + np.array([0.0, 0.0, 0.10])),
        Waypoint("descend", first + 1, "reach", OPEN, lambda: grasp, tol=0.006, max_steps=60),
        Waypoint("close", first + 1, "grip", CLOSE),
        Waypoint("twist", first + 1, "reach", CLOSE, lambda: grasp, tol=0.02, max_steps=60, yaw=0.9 * sign),
        Waypoint("open", first + 1, "grip", OPEN),
        Waypoint("retreat", first + 1, "reach", OPEN, lambda: scene.ee_pos() + np.array([0.0, 0.0, 0.10])),
    ]
    return Script(subtasks, waypoints)


def script_for(scene: LiberoScene, task: Task) -> Script:
    """The waypoint script for a task's goal, predicate by predicate in BDDL order."""
    subtasks: list[PlannedSubtask] = []
    waypoints: list[Waypoint] = []
    for pred in task.goal:
        if pred[0] in ("On", "In") and len(pred) == 3:
            part = pick_and_place(scene, task, pred[1], pred[2], pred[0], first=len(subtasks))
        elif pred[0] in ("TurnOn", "TurnOff") and len(pred) == 2:
            part = turn_knob(scene, task, pred[1], pred[0] == "TurnOn", first=len(subtasks))
        else:
            raise ScriptError(f"no scripted policy for the goal predicate ({' '.join(pred)})")
        if waypoints and waypoints[-1].phase == "retreat":
            # Moving away after a release is already the way to the next goal's object.
            waypoints[-1] = replace(waypoints[-1], subtask=len(subtasks))
        subtasks += part.subtasks
        waypoints += part.waypoints
    return Script(subtasks, waypoints)


def step_budget(script: Script) -> int:
    """The most env steps a script can take (each waypoint ends at its limit at the latest)."""
    return sum(wp.max_steps if wp.kind == "reach" else wp.max_steps // 4 for wp in script.waypoints)


def run_script(scene: LiberoScene, script: Script, on_step: Callable[[np.ndarray], None],
               controller: PoseController | None = None,
               after_step: Callable[[np.ndarray], None] | None = None) -> Rollout:
    """Execute a script; `on_step(action)` is called before every env step and `after_step(action)`
    right after it (to record what the step's observation shows)."""
    ctl = controller or PoseController(scene)
    out = Rollout()
    step = 0
    for wp in script.waypoints:
        start = step
        target = wp.target() if wp.target is not None else None
        for action in _waypoint_actions(scene, ctl, wp, target):
            on_step(action)
            scene.env.step(action)
            if after_step is not None:
                after_step(action)
            step += 1
        out.phases.append(PhaseRecord(wp.phase, wp.subtask, start, step))
    out.steps = step
    out.completed = True
    return out


def _waypoint_actions(scene: LiberoScene, ctl: PoseController, wp: Waypoint, target: np.ndarray | None) -> Iterator[np.ndarray]:
    if wp.kind == "reach":
        assert target is not None
        for _ in range(wp.max_steps):
            turned = not wp.yaw or np.linalg.norm(ctl.orientation_error(wp.yaw)) < 0.05
            if np.linalg.norm(target - scene.ee_pos()) < wp.tol and turned:
                return
            yield ctl.action(target, wp.grip, wp.yaw)
        return
    # The arm holds still (an exact no-op apart from the gripper, as in human LIBERO demos,
    # which OpenVLA's regeneration then drops) until the fingers stop moving.
    previous = None
    still = np.zeros(7)
    still[6] = wp.grip
    for n in range(wp.max_steps // 4):
        q = scene.gripper_qpos()
        width = float(q[0] - q[1])
        if n >= 3 and previous is not None and abs(width - previous) < GRIPPER_STILL:
            return
        previous = width
        yield still.copy()
