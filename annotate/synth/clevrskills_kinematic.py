"""Kinematic ClevrSkills-layout demos for fixtures and benchmarks (no physics, no simulator).

A scripted oracle with ClevrSkills' solver structure (Solver > PickMove3dPlaceSolver >
Move3dSolver / PickSolver / Move3dSolver / PlaceOnActorSolver | PlaceSolver) drives a point end
effector between waypoints with a speed-limited proportional controller; objects are carried
rigidly while suction holds them. The trace, the arrays and the optional top-down video are
written in the exact native layout by native.write_episode, so tests know the ground truth
(segment boundaries, where each subtask ends) of what the reader must recover, and benchmarks
can make thousands of episodes in seconds. Physically simulated demos come from
`annotate clevrskills generate` (ManiSkill3 / SAPIEN).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from annotate.formats.clevrskills import GROUP_FOLDERS, NativeEpisode, write_episode

COLORS = {
    "red": (200, 40, 40), "green": (40, 170, 60), "blue": (40, 70, 200), "yellow": (220, 200, 40),
    "purple": (140, 60, 170), "orange": (235, 130, 30), "cyan": (40, 190, 200), "pink": (230, 120, 170),
}
SHAPES = ("cube", "cylinder", "hexagon")
HALF_HEIGHT = {"cube": 0.02, "cylinder": 0.02, "hexagon": 0.015}
HOME = np.array([-0.1, 0.0, 0.30])
NEUTRAL_Q = np.array([0.0, 1.0, 0.0, 0.0])  # tool z pointing down (ClevrSkills [0, -1, 0, 0] up to sign)
MAX_STEP = 0.025  # metres per control step
SIDES = {"left of": np.array([0.0, 1.0]), "right of": np.array([0.0, -1.0]),
         "in front of": np.array([1.0, 0.0]), "behind": np.array([-1.0, 0.0])}


@dataclass
class _Obj:
    name: str
    uid: int
    pos: np.ndarray
    shape: str
    color: str

    @property
    def name_id(self) -> str:
        return f"{self.name}_{self.uid}"

    @property
    def top(self) -> float:
        return self.pos[2] + HALF_HEIGHT[self.shape]


class _Recorder:
    """Steps the point end effector and records ClevrSkills' per-step arrays and trace."""

    def __init__(self, rng: np.random.Generator, objects: list[_Obj], prompts: list[str]) -> None:
        self.rng = rng
        self.objects = objects
        self.ee = HOME.copy()
        self.held: _Obj | None = None
        self.vacuum = False
        self.positions = [self.ee.copy()]
        self.vacuum_on = [False]
        self.grasping = [False]
        self.ready = [np.zeros(5, bool)]
        self.object_track = [[o.pos.copy() for o in objects]]
        self.actions: list[np.ndarray] = []
        self.trace: list[list[dict[str, Any]]] = []
        self.truth: list[tuple[int, int, str, bool]] = []  # (start, stop, solver, moving)
        self.top = self._state("Solver", prompts=list(prompts))

    def _state(self, solver: str, **fields: Any) -> dict[str, Any]:
        return {"solver_class": solver, "solver_python_id": int(self.rng.integers(1 << 40)),
                "solver_random_id": int(self.rng.integers(1_000_000_000)), "action_emitted": False, **fields}

    def _step(self, delta: np.ndarray, vacuum: bool, levels: list[dict[str, Any]]) -> None:
        noise = self.rng.normal(0, 0.0004, 3)
        move = delta + noise
        self.ee = self.ee + move
        self.vacuum = vacuum
        if self.held is not None:
            self.held.pos = self.held.pos + move
        # action in the end-effector frame (tool z down: world (x, y, z) -> (x, -y, -z)), +-1 = +-0.1 m
        a = np.zeros(7)
        a[:3] = np.clip(move * np.array([1, -1, -1]) / 0.1, -1, 1)
        a[6] = 1.0 if vacuum else -1.0
        self.actions.append(a)
        stack = [dict(s) for s in levels]
        for s in stack:
            s["action_emitted"] = False
        stack[-1]["action_emitted"] = True
        self.trace.append(stack)
        touching = self.held is not None or any(
            np.linalg.norm(self.ee[:2] - o.pos[:2]) < 0.02 and abs(self.ee[2] - o.top) < 0.004 for o in self.objects)
        self.positions.append(self.ee.copy())
        self.vacuum_on.append(vacuum)
        self.grasping.append(self.held is not None)
        self.ready.append(np.full(5, touching))
        self.object_track.append([o.pos.copy() for o in self.objects])

    def run(self, solver: str, levels: list[dict[str, Any]], target: np.ndarray, vacuum: bool,
            moving: bool, tol: float = 0.003) -> None:
        """Drive to `target` under one leaf solver (its own random id), recording the segment."""
        start = len(self.actions)
        for _ in range(400):
            d = target - self.ee
            if np.linalg.norm(d) < tol and len(self.actions) > start:
                break
            step = d * 0.5
            n = np.linalg.norm(step)
            if n > MAX_STEP:
                step *= MAX_STEP / n
            self._step(step, vacuum, levels)
        self.truth.append((start, len(self.actions), solver, moving))

    def hold(self, solver: str, levels: list[dict[str, Any]], steps: int, vacuum: bool) -> None:
        start = len(self.actions)
        for _ in range(steps):
            self._step(np.zeros(3), vacuum, levels)
        self.truth.append((start, len(self.actions), solver, False))


def _pick_and_place(rec: _Recorder, obj: _Obj, dest_xy: np.ndarray, dest_z: float, target_obj: _Obj | None,
                    area: tuple[str, _Obj] | None, start_held: bool = False) -> None:
    lift = 0.03
    fields: dict[str, Any] = {"actor": (obj.name, obj.uid), "target_actor": (target_obj.name, target_obj.uid) if target_obj else None,
                              "target_pose": None, "target_pose_name": None, "match_ori": False, "lift": lift}
    if area is not None:
        side, other = area
        fields.update({"target_pose_function": "in_area", "area_description": side,
                       "area_actor": (other.name, other.uid), "area_direction": np.array([*SIDES[side], 0.0]),
                       "target_pose": ([float(dest_xy[0]), float(dest_xy[1]), float(dest_z)], [1.0, 0.0, 0.0, 0.0]),
                       "target_pose_name": f"area {side} {other.name}"})
    pmp = rec._state("PickMove3dPlaceSolver", **fields)
    top = rec.top
    if not start_held:
        above = np.array([obj.pos[0], obj.pos[1], obj.top + 0.03])
        move = rec._state("Move3dSolver", target_pose=(above.tolist(), NEUTRAL_Q.tolist()), match_ori=False, vacuum=False,
                          target_pose_name=f"{{obj:{obj.name_id}}}", grasped_actors=[])
        rec.run("Move3dSolver", [top, pmp, move], above, vacuum=False, moving=True)
        pick = rec._state("PickSolver", actor=(obj.name, obj.uid), lift=lift)
        # descend to the object's top, suction on, lift: one PickSolver segment
        start = len(rec.actions)
        for target, vac in (((obj.pos[0], obj.pos[1], obj.top), False), ((obj.pos[0], obj.pos[1], obj.top), True)):
            for _ in range(60):
                d = np.array(target) - rec.ee
                if np.linalg.norm(d) < 0.002 and (vac or len(rec.actions) > start):
                    break
                step = d * 0.6
                n = np.linalg.norm(step)
                if n > MAX_STEP:
                    step *= MAX_STEP / n
                rec._step(step, vac, [top, pmp, pick])
            if vac:
                rec.held = obj
                rec._step(np.zeros(3), True, [top, pmp, pick])
        for _ in range(3):
            rec._step(np.array([0.0, 0.0, lift / 3]), True, [top, pmp, pick])
        rec.truth.append((start, len(rec.actions), "PickSolver", False))
    offset = rec.ee[2] - obj.pos[2]
    carry_target = np.array([dest_xy[0], dest_xy[1], dest_z + offset + lift])
    carry = rec._state("Move3dSolver", target_pose=(carry_target.tolist(), NEUTRAL_Q.tolist()), match_ori=False, vacuum=True,
                       target_pose_name=fields["target_pose_name"] or f"{{obj:{target_obj.name_id}}}",
                       grasped_actors=[(obj.name, obj.uid)])
    rec.run("Move3dSolver", [top, pmp, carry], carry_target, vacuum=True, moving=True)
    place_cls = "PlaceOnActorSolver" if target_obj is not None else "PlaceSolver"
    place_fields = {"actor": (obj.name, obj.uid), "target_pose": (carry_target.tolist(), NEUTRAL_Q.tolist()),
                    "target_pose_name": fields["target_pose_name"], "match_ori_2d": False, "drop_distance": lift}
    if target_obj is not None:
        place_fields["target_actor"] = (target_obj.name, target_obj.uid)
    place = rec._state(place_cls, **place_fields)
    rec.run(place_cls, [top, pmp, place], carry_target - np.array([0, 0, lift - 0.002]), vacuum=True, moving=False)
    rec.held = None
    rec.hold("PickMove3dPlaceSolver", [top, pmp], steps=2, vacuum=False)


def make_episode(group: str, num_objects: int, seed: int, video_size: int | None = 256) -> tuple[NativeEpisode, list[tuple[int, int, str, bool]]]:
    """One kinematic demo of a task group with `num_objects` objects, and its true segments."""
    if group not in GROUP_FOLDERS:
        raise ValueError(f"unknown task group {group!r}; expected one of {sorted(GROUP_FOLDERS)}")
    rng = np.random.default_rng(seed)
    colors = rng.choice(list(COLORS), size=num_objects, replace=False)
    objects: list[_Obj] = []
    while len(objects) < num_objects:
        xy = np.array([rng.uniform(-0.30, 0.05), rng.uniform(-0.25, 0.25)])
        if all(np.linalg.norm(xy - o.pos[:2]) > 0.12 for o in objects):
            shape = str(rng.choice(SHAPES))
            color = str(colors[len(objects)])
            objects.append(_Obj(f"{color} {shape}", int(rng.integers(10, 99)), np.array([*xy, HALF_HEIGHT[shape]]), shape, color))
    if group == "place-next-to":
        a, b = objects[0], objects[1]
        side = str(rng.choice(list(SIDES)))
        prompt = f"Pick and place {{obj:{a.name_id}}} {side} {{obj:{b.name_id}}}"
    elif group == "place-on-top":
        a, b = objects[0], objects[1]
        prompt = f"Pick and place {{obj:{a.name_id}}} on {{obj:{b.name_id}}}"
    else:
        pairs = [f"{{obj:{objects[i + 1].name_id}}} on {{obj:{objects[i].name_id}}}" for i in range(num_objects - 1)]
        prompt = "Stack " + (", ".join(pairs[:-1]) + ", and " + pairs[-1] if len(pairs) > 1 else pairs[0])
    rec = _Recorder(rng, objects, [prompt])
    if group == "place-next-to":
        dest = b.pos[:2] + SIDES[side] * 0.10
        _pick_and_place(rec, a, dest, a.pos[2], None, (side, b))
    elif group == "place-on-top":
        _pick_and_place(rec, a, b.pos[:2], b.top + HALF_HEIGHT[a.shape], b, None)
    else:
        for i in range(num_objects - 1):
            lower, upper = objects[i], objects[i + 1]
            _pick_and_place(rec, upper, lower.pos[:2], lower.top + HALF_HEIGHT[upper.shape], lower, None)
    rec.hold("Solver", [rec.top], steps=3, vacuum=False)

    t = len(rec.actions)
    positions = np.array(rec.positions)
    ee_pose = np.concatenate([positions, np.tile(NEUTRAL_Q, (t + 1, 1))], axis=1)
    success = np.zeros(t, bool)
    success[-3:] = True
    textures = {o.name_id: [o.color, list(COLORS[o.color])] for o in objects}
    info = {"prompts": [prompt], "textual_description": "", "textures": textures}
    ep_info = {"episode_id": seed, "episode_seed": seed, "control_mode": "pd_ee_delta_pose", "elapsed_steps": t,
               "reset_kwargs": {"seed": seed}, "info": {"success": True}, "generator": "kinematic"}
    videos = {}
    track = np.array(rec.object_track)  # (T+1, N, 3)
    if video_size:
        videos["base_camera"] = _render(positions, track, objects, video_size)
    ep = NativeEpisode(
        actions=np.array(rec.actions), ee_pose=ee_pose, vacuum_on=np.array(rec.vacuum_on),
        vacuum_grasping=np.array(rec.grasping), vacuum_ready=np.array(rec.ready), success=success,
        trace=rec.trace, info=info, ep_info=ep_info, rewards=success.astype(np.float64),
        arrays={"extra/actors.npy": track.reshape(t + 1, -1)}, videos=videos,
    )
    return ep, rec.truth


def _render(ee: np.ndarray, track: np.ndarray, objects: list[_Obj], size: int) -> np.ndarray:
    """A top-down view: table, objects as coloured squares / discs, the end effector as a ring."""
    frames = np.empty((len(ee), size, size, 3), np.uint8)
    yy, xx = np.mgrid[0:size, 0:size]
    scale = size / 0.7  # metres -> pixels; the view spans x in [-0.45, 0.25], y in [-0.35, 0.35]

    def px(p: np.ndarray) -> tuple[float, float]:
        return (0.35 - p[1]) * scale, (0.25 - p[0]) * scale  # (col, row)

    for t in range(len(ee)):
        img = np.full((size, size, 3), (196, 178, 150), np.uint8)
        for o, p in sorted(zip(objects, track[t]), key=lambda op: op[1][2]):
            c, r = px(p)
            half = (0.02 + p[2] * 0.1) * scale
            if o.shape == "cylinder":
                mask = (xx - c) ** 2 + (yy - r) ** 2 <= half**2
            else:
                mask = (np.abs(xx - c) <= half) & (np.abs(yy - r) <= half)
            img[mask] = COLORS[o.color]
        c, r = px(ee[t])
        rad = (0.01 + ee[t][2] * 0.04) * scale
        ring = np.abs(np.sqrt((xx - c) ** 2 + (yy - r) ** 2) - rad) <= 1.5
        img[ring] = (30, 30, 30)
        frames[t] = img
    return frames


def write_dataset(root: str | Path, composition: dict[str, dict[int, int]], seed: int = 0, video_size: int | None = 256) -> list[Path]:
    """Write kinematic demos as <root>/<task folder>/traj_<seed>/; composition {group: {objects: count}}."""
    root = Path(root)
    out = []
    s = seed
    for group, counts in composition.items():
        for num_objects, count in counts.items():
            for _ in range(count):
                ep, _ = make_episode(group, num_objects, s, video_size)
                out.append(write_episode(root / f"{GROUP_FOLDERS[group]}_{num_objects}" / f"traj_{s}", ep))
                s += 1
    return out
