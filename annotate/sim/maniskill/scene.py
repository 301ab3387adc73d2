"""The ManiSkill3 environment: a table, the Panda stick at ClevrSkills' base pose, the plan's objects.

The objects differ per episode (shape, colour, count), so every reset reconfigures the scene from
the plan passed in the reset options; ManiSkill rebuilds actors and cameras then, which on the
CPU costs a few milliseconds next to the episode. Cameras are ClevrSkills' two: a base camera in
front of the table looking back at the robot (world +y appears on the image's right) and a hand
camera on the tool, looking along the stick. Success is not ManiSkill's business here: the
episode runner evaluates the task's predicates with the suction state ManiSkill does not know.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.types import SimConfig

from annotate.sim.maniskill import agent as robot
from annotate.sim.maniskill.shapes import SHAPES, hexagon_obj_file
from annotate.sim.maniskill.tasks import TaskPlan, sample_plan
from annotate.sim.vulkan import cache_dir

ENV_ID = "HytClevrSkills-v0"
SIM_FREQ, CONTROL_FREQ = 200, 20
TABLE_HALF = (0.9, 0.9, 0.05)  # the table top's half extents; its surface is z = 0
TABLE_CENTER_X = -0.45
TABLE_RGB = (0.72, 0.62, 0.50)
FRICTION = (0.9, 0.7)  # static, dynamic: primitives stay where they are put and stack
SPAWN_LIFT = 1e-4  # objects start this far above the table (no initial interpenetration)
BASE_CAMERA_EYE, BASE_CAMERA_TARGET = (0.24, 0.0, 0.44), (-0.22, 0.0, 0.02)
HAND_CAMERA_EYE, HAND_CAMERA_TARGET = (0.06, 0.0, -0.12), (0.0, 0.0, 0.12)  # in the tool tip's frame (z = along the stick)


def _quat_z(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


@register_env(ENV_ID, max_episode_steps=100_000)
class HytClevrSkillsEnv(BaseEnv):
    """One ClevrSkills-style tabletop scene per reset, built from `options["plan"]`."""

    SUPPORTED_ROBOTS = [robot.UID]
    agent: robot.HytPandaStick

    def __init__(self, *args: Any, camera_size: int = 256, cameras: bool = True, **kwargs: Any) -> None:
        self.camera_size = camera_size
        self.cameras = cameras
        self.plan: TaskPlan | None = None
        self.objects: list[Actor] = []
        super().__init__(*args, robot_uids=robot.UID, **kwargs)

    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ)

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        if not self.cameras:
            return []
        size = self.camera_size
        base = CameraConfig("base_camera", sapien_utils.look_at(BASE_CAMERA_EYE, BASE_CAMERA_TARGET), size, size,
                            np.deg2rad(58), 0.01, 10)
        hand = CameraConfig("hand_camera", sapien_utils.look_at(HAND_CAMERA_EYE, HAND_CAMERA_TARGET, up=(1, 0, 0)),
                            size, size, np.deg2rad(80), 0.01, 10, mount=self.agent.tcp)
        return [base, hand]

    @property
    def _default_human_render_camera_configs(self) -> list[CameraConfig]:
        return []

    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, robot.BASE_POSE)

    def _load_scene(self, options: dict) -> None:
        # ManiSkill resets once inside its constructor, before any plan is given: a stand-in scene
        plan: TaskPlan = options.get("plan") or sample_plan("place-on-top", 2, 0)
        self.plan = plan
        material = sapien.physx.PhysxMaterial(static_friction=FRICTION[0], dynamic_friction=FRICTION[1], restitution=0.0)
        table = self.scene.create_actor_builder()
        pose = sapien.Pose([0, 0, -TABLE_HALF[2]])
        table.add_box_collision(pose, half_size=TABLE_HALF, material=material)
        table.add_box_visual(pose, half_size=TABLE_HALF, material=sapien.render.RenderMaterial(base_color=[*TABLE_RGB, 1]))
        table.initial_pose = sapien.Pose([TABLE_CENTER_X, 0, 0])
        self.table = table.build_static(name="table")
        self.objects = []
        for k, spec in enumerate(plan.objects):
            shape = SHAPES[spec.shape]
            b = self.scene.create_actor_builder()
            look = sapien.render.RenderMaterial(base_color=[*spec.rgb, 1.0], roughness=0.6)
            if shape.name == "cube":
                half = [shape.half_height] * 3
                b.add_box_collision(half_size=half, material=material)
                b.add_box_visual(half_size=half, material=look)
            elif shape.name == "cylinder":  # SAPIEN's cylinders lie along x; stand them up
                up = sapien.Pose(q=[np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])
                b.add_cylinder_collision(up, radius=shape.radius, half_length=shape.half_height, material=material)
                b.add_cylinder_visual(up, radius=shape.radius, half_length=shape.half_height, material=look)
            else:
                mesh = str(hexagon_obj_file(cache_dir() / "meshes", shape))
                b.add_convex_collision_from_file(mesh, material=material)
                b.add_visual_from_file(mesh, material=look)
            # parked apart until _initialize_episode puts it on the table
            b.initial_pose = sapien.Pose([2.0 + 0.2 * k, 0, shape.half_height])
            self.objects.append(b.build(name=spec.name))

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        self.agent.reset(torch.tensor(robot.HOME_QPOS, dtype=torch.float32)[None])
        self.agent.robot.set_pose(robot.BASE_POSE)
        assert self.plan is not None
        for actor, spec in zip(self.objects, self.plan.objects):
            z = SHAPES[spec.shape].half_height + SPAWN_LIFT
            actor.set_pose(sapien.Pose([spec.xy[0], spec.xy[1], z], _quat_z(spec.yaw)))

    def evaluate(self) -> dict:
        return {}

    def _get_obs_extra(self, info: dict) -> dict:
        return {}


def make_env(cameras: bool, camera_size: int, render_backend: str) -> HytClevrSkillsEnv:
    """A CPU-simulated env; with cameras it renders base and hand rgb at camera_size^2."""
    import gymnasium as gym

    env = gym.make(
        ENV_ID, obs_mode="rgb" if cameras else "none", reward_mode="none", control_mode=robot.CONTROL_MODE,
        sim_backend="cpu", render_backend=render_backend, cameras=cameras, camera_size=camera_size,
    )
    return env.unwrapped


def object_ids(env: HytClevrSkillsEnv) -> list[int]:
    """SAPIEN's per-scene ids of the objects: the `_<id>` of ClevrSkills' `<name>_<id>` names."""
    return [int(a._objs[0].per_scene_id) for a in env.objects]

