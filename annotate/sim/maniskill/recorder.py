"""Per-step recording of one generated episode, in ClevrSkills' arrays, into a NativeEpisode.

Observation rows (T+1, row 0 the reset) hold what the scene looked like before each action and
after the last; step rows (T) hold the action, the solver trace entry, the action labels, the
success flag and the reward of that action. The recorder reads only the simulator and the
suction cup, never the oracle's intentions, so what it writes is what happened.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from annotate.sim.maniskill.suction import SuctionCup
from annotate.sim.maniskill.world import World, quat_to_matrix
from annotate.formats.clevrskills import NativeEpisode

CAMERAS = ("base_camera", "hand_camera")
CAMERA_PARAMS = ("cam2world_gl", "extrinsic_cv", "intrinsic_cv")


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def mesh_bbox(corners_world: np.ndarray, extrinsic_cv: np.ndarray, intrinsic_cv: np.ndarray, size: int) -> np.ndarray:
    """ClevrSkills' actor_mesh_bbox: [[xmin, ymin, 1], [xmax, ymax, 1]] of the projected outline,
    clipped to the image (all zeros when the object is behind the camera)."""
    cam = extrinsic_cv[:3, :3] @ corners_world.T + extrinsic_cv[:3, 3:4]
    front = cam[2] > 1e-4
    if not front.any():
        return np.zeros((2, 3))
    uv = intrinsic_cv @ cam[:, front]
    uv = uv[:2] / uv[2]
    lo = np.clip(uv.min(axis=1), 0, size - 1)
    hi = np.clip(uv.max(axis=1), 0, size - 1)
    return np.array([[lo[0], lo[1], 1.0], [hi[0], hi[1], 1.0]])


class Recorder:
    def __init__(self, world: World, cup: SuctionCup, names: list[str], images: bool, image_size: int) -> None:
        self.world = world
        self.cup = cup
        self.names = names  # "<name>_<id>" per object
        self.images = images
        self.image_size = image_size
        self.obs: dict[str, list[np.ndarray]] = {k: [] for k in (
            "ee_pose", "ee_velocity", "qpos", "qvel", "vacuum_on", "vacuum_grasping", "vacuum_ready", "actors", "env_states")}
        self.frames: dict[str, list[np.ndarray]] = {c: [] for c in CAMERAS}
        self.params: dict[str, dict[str, list[np.ndarray]]] = {c: {p: [] for p in CAMERA_PARAMS} for c in CAMERAS}
        self.boxes: dict[str, dict[str, list[np.ndarray]]] = {c: {n: [] for n in names} for c in CAMERAS}
        self.actions: list[np.ndarray] = []
        self.trace: list[list[dict[str, Any]]] = []
        self.labels: dict[int, dict[str, str]] = {}
        self.success: list[bool] = []
        self.rewards: list[float] = []

    def observe(self, obs: Any) -> None:
        """Record one observation row from the simulator (and the env's rgb obs, when rendering)."""
        w, env = self.world, self.world.env
        o = self.obs
        o["ee_pose"].append(w.ee_pose())
        o["ee_velocity"].append(w.ee_velocity())
        o["qpos"].append(_np(env.agent.robot.get_qpos())[0].astype(np.float64))
        o["qvel"].append(_np(env.agent.robot.get_qvel())[0].astype(np.float64))
        o["vacuum_on"].append(np.array(self.cup.on))
        o["vacuum_grasping"].append(np.array(self.cup.held is not None))
        o["vacuum_ready"].append(np.array([self.cup.ready()]))
        o["actors"].append(np.concatenate([w.actor_state(k) for k in range(len(w.entities))]))
        o["env_states"].append(_np(env.get_state())[0].astype(np.float64))
        if not self.images:
            return
        for cam in CAMERAS:
            self.frames[cam].append(_np(obs["sensor_data"][cam]["rgb"])[0].astype(np.uint8))
            params = {p: _np(obs["sensor_param"][cam][p])[0].astype(np.float64) for p in CAMERA_PARAMS}
            for p in CAMERA_PARAMS:
                self.params[cam][p].append(params[p])
            for k, name in enumerate(self.names):
                pose = w.pose(k)
                corners = w.shapes[k].corners @ quat_to_matrix(pose[3:]).T + pose[:3]
                self.boxes[cam][name].append(mesh_bbox(corners, params["extrinsic_cv"], params["intrinsic_cv"], self.image_size))

    def act(self, action: np.ndarray, levels: list[dict[str, Any]], labels: dict[str, str]) -> None:
        self.actions.append(np.asarray(action, dtype=np.float64))
        self.trace.append(levels)
        self.labels[len(self.actions)] = labels  # ClevrSkills keys action labels by 1-based step

    def outcome(self, success: bool, reward: float) -> None:
        self.success.append(bool(success))
        self.rewards.append(float(reward))

    @property
    def num_steps(self) -> int:
        return len(self.actions)

    def episode(self, info: dict[str, Any], ep_info: dict[str, Any]) -> NativeEpisode:
        o = {k: np.stack(v) for k, v in self.obs.items()}
        arrays = {
            "agent/qpos.npy": o["qpos"], "agent/qvel.npy": o["qvel"], "agent/ee_velocity.npy": o["ee_velocity"],
            "extra/actors.npy": o["actors"], "env_states.npy": o["env_states"],
        }
        videos = {}
        if self.images:
            for cam in CAMERAS:
                videos[cam] = np.stack(self.frames[cam])
                for p in CAMERA_PARAMS:
                    arrays[f"camera_param/{cam}/{p}.npy"] = np.stack(self.params[cam][p])
                for name in self.names:
                    arrays[f"extra/actor_mesh_bbox/{cam}/{name}.npy"] = np.stack(self.boxes[cam][name])
        return NativeEpisode(
            actions=np.stack(self.actions), ee_pose=o["ee_pose"], vacuum_on=o["vacuum_on"],
            vacuum_grasping=o["vacuum_grasping"], vacuum_ready=o["vacuum_ready"], success=np.array(self.success),
            trace=self.trace, info=info, ep_info=ep_info, rewards=np.array(self.rewards), arrays=arrays,
            action_labels=self.labels, videos=videos,
        )
