"""The oracle: ClevrSkills' solver hierarchy, re-implemented for the Panda stick and its suction cup.

Structure and order follow ClevrSkills' solvers (solver.py, pick_move3d_place_solver.py,
move3d_solver.py, pick_solver.py, place_solver.py): the top `Solver` takes the first unsatisfied
predicate of the task and hands it to a `PickMove3dPlaceSolver`, which chains
`Move3dSolver` (to above the object, suction off) -> `PickSolver` (descend, suction on, lift) ->
`Move3dSolver` (carrying, suction on, to above the target) -> `PlaceSolver` /
`PlaceOnActorSolver` (lower, release), and then holds still until the predicate holds. When the
object starts in the cup the first two never run, because the chain is chosen afresh from the
scene at every step, exactly as ClevrSkills does it. Each solver keeps an `action_state` dict
with the fields ClevrSkills records; every step the recorder copies the states of the active
chain (top level first) into the trace, and exactly one level, the deepest, emits the action.

Differences, on purpose: Move3dSolver flies straight lines over a clearance height instead of
planning with mplib (the scenes are primitives on a table, and mplib is not available with
numpy 2); solver ids come from the episode's seeded generator rather than id() and the global
numpy RNG, so a seed reproduces its trace byte for byte; PlaceSolver lowers to a few millimetres
above the support before releasing, since the stick's single cup has no slack to drop from.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from annotate.sim.maniskill import agent as robot
from annotate.sim.maniskill.predicates import TaskChecks
from annotate.sim.maniskill.suction import SuctionCup
from annotate.sim.maniskill.tasks import SIDES, TaskPlan
from annotate.sim.maniskill.world import World, quat_multiply, quat_to_matrix, rotvec_between

VACUUM_ON, VACUUM_OFF = 1.0, -1.0
TOOL_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # tool z pointing at the table ([w, x, y, z])
MAX_STEP = 0.035  # metres of commanded tool motion per control step (the PD arm follows at about half)
SLOW_STEP = 0.008  # near contact: descending onto an object or a support
LIFT = 0.03  # ClevrSkills' PickMove3dPlaceSolver default: lift and hover height
ABOVE = 0.03  # "above the object": the tip this far over its top face
CLEARANCE = 0.04  # Move3dSolver flies this high over everything it could hit
ARRIVED = 0.005  # Move3dSolver is done within this of its target
WAYPOINT = 0.015  # intermediate waypoints are passed within this
PICK_XY = 0.03  # ClevrSkills: PickSolver takes over within this of the object (xy)
DESCEND_XY = 0.02  # PickSolver descends within this (xy)
ABOVE_TARGET = 0.03  # ClevrSkills: PlaceSolver takes over within this of the target (xy)
PLACE_XY = 0.003  # PlaceSolver lowers once the object is this close to the target (xy)
DROP = 0.004  # PlaceSolver releases with the object's bottom this far above its support
AT_TARGET = 0.03  # ClevrSkills' actor_is_at_target_pose distance threshold


@dataclass
class Ctx:
    """What every solver of one episode shares."""

    world: World
    cup: SuctionCup
    checks: TaskChecks
    plan: TaskPlan
    ids: list[int]
    prompts: list[str]
    rng: np.random.Generator
    step_index: int = 0
    # The oracle's own account of who acted when: (first step, solver class) per run of actions
    # emitted by one solver instance. Tests check that the trace's segmentation recovers it.
    emissions: list[tuple[int, str]] = field(default_factory=list)
    _last_emitter: object = None

    def actor(self, k: int | None) -> tuple[str, int] | None:
        """ClevrSkills' at_get_actor: (name, id)."""
        return None if k is None else (self.plan.objects[k].name, self.ids[k])

    def describe(self, k: int) -> str:
        """ClevrSkills' get_actor_description: the {obj:<name>_<id>} placeholder."""
        return f"{{obj:{self.plan.objects[k].name}_{self.ids[k]}}}"

    def grasped(self) -> list[tuple[str, int]]:
        return [] if self.cup.held is None else [self.actor(self.cup.held)]  # type: ignore[list-item]


def neutral_orientation(p: np.ndarray) -> np.ndarray:
    """Tool down, turned about z to face away from the robot base (ClevrSkills' "orbit")."""
    rel = p[:2] - np.asarray(robot.BASE_POSE.p[:2])
    yaw = float(np.arctan2(rel[1], rel[0]))
    return quat_multiply(np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), TOOL_DOWN)


def goto_action(world: World, target: np.ndarray, vacuum: float, max_step: float = MAX_STEP) -> np.ndarray:
    """The 7-d action moving the tip towards `target` (world) by at most max_step, tool frame."""
    ee = world.ee_pose()
    delta = np.asarray(target, dtype=np.float64) - ee[:3]
    n = float(np.linalg.norm(delta))
    if n > max_step:
        delta *= max_step / n
    rot = quat_to_matrix(ee[3:])
    pos = np.clip(rot.T @ delta / robot.POS_SCALE, -1.0, 1.0)
    turn = rotvec_between(ee[3:], neutral_orientation(ee[:3])) / robot.ROT_SCALE
    norm = float(np.linalg.norm(turn))
    if norm > 1.0:
        turn /= norm
    return np.concatenate([pos, turn, [vacuum]])


def pose_tuple(p: np.ndarray, q: np.ndarray | None = None) -> tuple[list[float], list[float]]:
    """ClevrSkills' at_get_pose: (p, q) as lists."""
    q = TOOL_DOWN if q is None else q
    return [float(x) for x in p], [float(x) for x in q]


class AbstractSolver(ABC):
    def __init__(self, ctx: Ctx) -> None:
        self.ctx = ctx
        self.sub: AbstractSolver | None = None
        self.action_state: dict[str, Any] = {
            "solver_class": type(self).__name__,
            # a stable stand-in for ClevrSkills' id(self): unique per instance, same per seed
            "solver_python_id": int(ctx.rng.integers(1 << 40, 1 << 47)) & ~0xF,
            "solver_random_id": int(ctx.rng.integers(1_000_000_000)),
            "action_emitted": False,
        }

    @abstractmethod
    def step(self) -> np.ndarray:
        """The action for this control step (the deepest active solver emits it)."""

    def is_done(self) -> bool:
        return False

    def emit(self, action: np.ndarray) -> np.ndarray:
        self.action_state["action_emitted"] = True
        if self.ctx._last_emitter is not self:
            self.ctx.emissions.append((self.ctx.step_index, type(self).__name__))
            self.ctx._last_emitter = self
        return action

    def hold(self, vacuum: float) -> np.ndarray:
        """ClevrSkills' return_hold_action: keep the tool where it is."""
        return self.emit(goto_action(self.ctx.world, self.ctx.world.ee_pose()[:3], vacuum))

    def reset_emitted(self) -> None:
        self.action_state["action_emitted"] = False
        if self.sub is not None:
            self.sub.reset_emitted()

    def chain(self) -> list[dict[str, Any]]:
        """This solver's state and its active sub-solvers', copied (the trace entry)."""
        states = [copy.deepcopy(self.action_state)]
        return states + (self.sub.chain() if self.sub is not None else [])

    def labels(self) -> dict[str, str]:
        return {"mid_act_label": "", "low_act_label": ""}


class Move3dSolver(AbstractSolver):
    """Fly the tip to a target: up to a clearance height, across, and down."""

    def __init__(self, ctx: Ctx, target: np.ndarray, vacuum: bool, target_pose_name: str | None, match_ori: bool = False) -> None:
        super().__init__(ctx)
        self.target = np.asarray(target, dtype=np.float64)
        self.vacuum = vacuum
        self.waypoints = self._plan()
        self._done = False
        self.action_state.update({
            "target_pose": pose_tuple(self.target, neutral_orientation(self.target)),
            "match_ori": match_ori, "vacuum": vacuum, "extend_bounds": 0.01,
            "target_pose_name": target_pose_name, "grasped": [], "check_done": True,
            "grasped_actors": ctx.grasped(),
        })

    def _plan(self) -> list[np.ndarray]:
        w, cup = self.ctx.world, self.ctx.cup
        ee = w.ee_pose()[:3]
        if np.linalg.norm(self.target[:2] - ee[:2]) < 0.03:
            return [self.target]
        others = [k for k in range(len(w.entities)) if k != cup.held]
        hang = 0.0 if cup.held is None else ee[2] - w.bottom_z(cup.held)  # tip to the held object's bottom
        clear = max([w.top_z(k) for k in others] + [0.0]) + hang + CLEARANCE
        path = []
        if ee[2] < clear - WAYPOINT:  # rise first; from higher up a straight line down to `clear` is safe
            path.append(np.array([ee[0], ee[1], clear]))
        if self.target[2] < clear - WAYPOINT:
            path.append(np.array([self.target[0], self.target[1], clear]))
        return path + [self.target]

    def step(self) -> np.ndarray:
        w = self.ctx.world
        self.action_state["grasped_actors"] = self.ctx.grasped()
        ee = w.ee_pose()[:3]
        while len(self.waypoints) > 1 and np.linalg.norm(self.waypoints[0] - ee) < WAYPOINT:
            self.waypoints.pop(0)
        self._done = len(self.waypoints) == 1 and np.linalg.norm(self.target - ee) < ARRIVED
        return self.emit(goto_action(w, self.waypoints[0], VACUUM_ON if self.vacuum else VACUUM_OFF))

    def is_done(self) -> bool:
        return self._done

    def labels(self) -> dict[str, str]:
        p = self.target
        return {"mid_act_label": "INDETERMINABLE", "low_act_label": f"Move to {{pos: [{p[0]:0.2f} {p[1]:0.2f} {p[2]:0.2f}]}}"}


class PickSolver(AbstractSolver):
    """Descend onto the object's top, suction on, lift it until its bottom clears `lift`."""

    def __init__(self, ctx: Ctx, actor: int, lift: float = LIFT) -> None:
        super().__init__(ctx)
        self.actor = actor
        self.lift = lift
        self._done = False
        self.action_state.update({"actor": ctx.actor(actor), "lift": lift})

    def step(self) -> np.ndarray:
        w, k = self.ctx.world, self.actor
        ee = w.ee_pose()[:3]
        self._done = False
        if self.ctx.cup.held == k:
            rise = 0.025 if w.bottom_z(k) < self.lift else 0.01
            self._done = w.bottom_z(k) >= self.lift
            return self.emit(goto_action(w, ee + [0.0, 0.0, rise], VACUUM_ON))
        obj = w.pos(k)
        top = w.top_z(k)
        if np.linalg.norm(ee[:2] - obj[:2]) < DESCEND_XY:
            # over the object: go down onto its top face with suction on (press 2 mm in)
            target = np.array([obj[0], obj[1], top - 0.002])
            fast = ee[2] - top > 0.02
            return self.emit(goto_action(w, target, VACUUM_ON, MAX_STEP if fast else SLOW_STEP))
        safe = max(ee[2], top + ABOVE)
        return self.emit(goto_action(w, np.array([obj[0], obj[1], safe]), VACUUM_OFF))

    def is_done(self) -> bool:
        return self._done

    def labels(self) -> dict[str, str]:
        text = f"Pick {self.ctx.describe(self.actor)}"
        return {"mid_act_label": text, "low_act_label": text}


class PlaceSolver(AbstractSolver):
    """Bring the held object over the target, lower it to just above its support, release."""

    def __init__(self, ctx: Ctx, actor: int, target: np.ndarray, target_pose_name: str | None, drop_distance: float = DROP) -> None:
        super().__init__(ctx)
        self.actor = actor
        self.target = np.asarray(target, dtype=np.float64)  # where the object's centre should rest
        self.drop = drop_distance
        self._done = False
        self.action_state.update({
            "actor": ctx.actor(actor), "target_pose": pose_tuple(self.target, ctx.world.pose(actor)[3:]),
            "match_ori_2d": False, "drop_distance": drop_distance, "target_pose_name": target_pose_name,
        })

    def current_target(self) -> np.ndarray:
        return self.target

    def step(self) -> np.ndarray:
        w, k = self.ctx.world, self.actor
        target = self.current_target()
        ee = w.ee_pose()[:3]
        if self.ctx.cup.held != k:
            self._done = True
            return self.emit(goto_action(w, ee, VACUUM_OFF))
        obj = w.pos(k)
        half = w.shapes[k].half_height
        drop_z = target[2] - half + self.drop  # where the object's bottom is let go
        if np.linalg.norm(obj[:2] - target[:2]) < PLACE_XY:
            gap = w.bottom_z(k) - drop_z
            if gap < 0:
                return self.emit(goto_action(w, ee, VACUUM_OFF))  # low enough: release
            delta = np.array([target[0] - obj[0], target[1] - obj[1], -gap - 0.002])
            return self.emit(goto_action(w, ee + delta, VACUUM_ON, SLOW_STEP))
        aim = np.array([target[0], target[1], obj[2]])  # line up first, at the carry's height
        return self.emit(goto_action(w, ee + (aim - obj), VACUUM_ON, SLOW_STEP))

    def is_done(self) -> bool:
        return self._done

    def labels(self) -> dict[str, str]:
        p = self.current_target()
        text = f"Place {self.ctx.describe(self.actor)} on {{pos:[{p[0]:.3f} {p[1]:.3f} {p[2]:.3f}]}}"
        return {"mid_act_label": text, "low_act_label": text}


class PlaceOnActorSolver(PlaceSolver):
    """PlaceSolver whose target moves with the object it is placed on."""

    def __init__(self, ctx: Ctx, actor: int, dest: int, target: np.ndarray, drop_distance: float = DROP) -> None:
        self.dest = dest
        self.relative = np.asarray(target, dtype=np.float64) - ctx.world.pos(dest)
        super().__init__(ctx, actor, target, ctx.describe(dest), drop_distance)
        self.action_state["target_actor"] = ctx.actor(dest)

    def current_target(self) -> np.ndarray:
        return self.ctx.world.pos(self.dest) + self.relative

    def step(self) -> np.ndarray:
        self.action_state["target_pose"] = pose_tuple(self.current_target(), self.ctx.world.pose(self.actor)[3:])
        return super().step()

    def labels(self) -> dict[str, str]:
        text = f"Place {self.ctx.describe(self.actor)} on {self.ctx.describe(self.dest)}"
        return {"mid_act_label": text, "low_act_label": text}


class PickMove3dPlaceSolver(AbstractSolver):
    """Pick an object up, carry it over its target, place it there; re-chosen from the scene each step."""

    def __init__(self, ctx: Ctx, actor: int, target_actor: int | None = None, target_xy: tuple[float, float] | None = None,
                 target_pose_name: str | None = None, extra: dict[str, Any] | None = None, lift: float = LIFT) -> None:
        super().__init__(ctx)
        self.actor = actor
        self.target_actor = target_actor
        self.lift = lift
        w = ctx.world
        half = w.shapes[actor].half_height
        if target_actor is not None:  # centred on the other object's top face
            self.relative = np.array([0.0, 0.0, w.shapes[target_actor].half_height + half])
            self._pose_name = ctx.describe(target_actor)
            target_pose = None
        else:
            assert target_xy is not None
            self.fixed = np.array([target_xy[0], target_xy[1], half])
            self._pose_name = target_pose_name or "UNSPECIFIED POSE"
            target_pose = pose_tuple(self.fixed, w.pose(actor)[3:])
        self._done = False
        self.action_state.update({
            "actor": ctx.actor(actor), "target_actor": ctx.actor(target_actor), "target_pose": target_pose,
            "target_pose_name": target_pose_name, "match_ori": False, "lift": lift, **(extra or {}),
        })

    def target_pose(self) -> np.ndarray:
        if self.target_actor is not None:
            return self.ctx.world.pos(self.target_actor) + self.relative
        return self.fixed

    def _at_target(self, target: np.ndarray) -> bool:
        return bool(np.linalg.norm(self.ctx.world.pos(self.actor) - target) <= AT_TARGET)

    def step(self) -> np.ndarray:
        ctx, w, k = self.ctx, self.ctx.world, self.actor
        if self.sub is not None and self.sub.is_done():
            self.sub = None
        target = self.target_pose()
        ee = w.ee_pose()[:3]
        if self.sub is None:
            if ctx.cup.held == k:
                if np.linalg.norm(w.pos(k)[:2] - target[:2]) <= ABOVE_TARGET:
                    if self.target_actor is not None:
                        self.sub = PlaceOnActorSolver(ctx, k, self.target_actor, target)
                    else:
                        self.sub = PlaceSolver(ctx, k, target, self._pose_name)
                else:
                    over = target + [0.0, 0.0, self.lift]  # the carry ends a bit above the target
                    self.sub = Move3dSolver(ctx, ee + (over - w.pos(k)), vacuum=True, target_pose_name=self._pose_name)
            elif self._done or self._at_target(target) or not w.is_static(k, lin=0.05, ang=1.0):
                # placed (or still settling): hold still with suction off
                self._done = self._done or (self._at_target(target) and w.is_static(k))
                return self.hold(VACUUM_OFF)
            elif np.linalg.norm(w.pos(k)[:2] - ee[:2]) <= PICK_XY:
                self.sub = PickSolver(ctx, k, self.lift)
            else:
                above = np.array([*w.pos(k)[:2], w.top_z(k) + ABOVE])
                self.sub = Move3dSolver(ctx, above, vacuum=False, target_pose_name=ctx.describe(k))
        assert self.sub is not None
        return self.sub.step()

    def is_done(self) -> bool:
        return self._done

    def labels(self) -> dict[str, str]:
        if self.target_actor is not None:
            mid = f"Place {self.ctx.describe(self.actor)} on {self.ctx.describe(self.target_actor)} without hitting anything else"
        else:
            p = self.fixed
            mid = f"Place {self.ctx.describe(self.actor)} on {{pos:[{p[0]:.3f} {p[1]:.3f} {p[2]:.3f}]}} without hitting anything else"
        low = self.sub.labels()["low_act_label"] if self.sub is not None else "Do nothing"
        return {"mid_act_label": mid, "low_act_label": low}


class Solver(AbstractSolver):
    """Top level: solve the task's predicates in order, one PickMove3dPlaceSolver each."""

    def __init__(self, ctx: Ctx) -> None:
        super().__init__(ctx)
        self.action_state["prompts"] = list(ctx.prompts)
        self.goal: int | None = None
        self._last_vacuum = VACUUM_OFF

    def _next_goal(self) -> int | None:
        for i in range(len(self.ctx.plan.goals)):
            if not self.ctx.checks.goal_done(i):
                return i
        return None

    def _solver_for(self, i: int) -> PickMove3dPlaceSolver:
        ctx = self.ctx
        k, ref = ctx.plan.goals[i]
        if ctx.plan.group != "place-next-to":
            return PickMove3dPlaceSolver(ctx, k, target_actor=ref)
        side = ctx.plan.side
        assert side is not None and ctx.plan.area is not None and ctx.plan.target_xy is not None
        half = ctx.world.shapes[k].half_height
        area_actor = ctx.actor(ref)
        assert area_actor is not None
        extra = {
            "target_pose_function": "in_area",
            "feasible_positions": np.column_stack([ctx.plan.area, np.full(len(ctx.plan.area), half)]).astype(np.float32),
            "area_description": side,
            "area_actor": area_actor,
            "area_direction": np.array([*SIDES[side], 0.0]),
        }
        name = f"area {side} {area_actor[0]}"
        return PickMove3dPlaceSolver(ctx, k, target_xy=ctx.plan.target_xy, target_pose_name=name, extra=extra)

    def step(self) -> np.ndarray:
        self.reset_emitted()
        if self.goal is None or self.ctx.checks.goal_done(self.goal):
            self.goal = self._next_goal()
            self.sub = self._solver_for(self.goal) if self.goal is not None else None
        if self.sub is not None:
            action = self.sub.step()
        else:
            action = self.hold(self._last_vacuum)
        self._last_vacuum = float(action[6])
        return action

    def labels(self) -> dict[str, str]:
        return self.sub.labels() if self.sub is not None else {"mid_act_label": "", "low_act_label": ""}
