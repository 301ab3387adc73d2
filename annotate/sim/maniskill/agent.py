"""The robot: ManiSkill3's offline Panda with a stick tool, driven like ClevrSkills' xArm.

ClevrSkills' xArm 6 with its vacuum gripper needs downloaded assets; the Panda "stick" ships with
ManiSkill3, and its tool tip (a 16 mm rod end) is where the suction cup sits (annotate.sim.
maniskill.suction). ClevrSkills commands `pd_ee_delta_pose` with position and rotation deltas in
the END-EFFECTOR frame; ManiSkill's default frame for that controller is the robot base, so this
agent adds a controller whose translation and rotation are both taken in the tool's own frame.
Normalised actions span [-1, 1] = +-0.1 m and +-0.1 rad, as in ClevrSkills, with the rotation
as an axis-angle vector (ClevrSkills' convention; ManiSkill's own controller reads XYZ Euler angles
and scales them by the negative lower bound, which would flip the sign of every recorded turn).
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.agents.controllers import PDEEPoseControllerConfig
from mani_skill.agents.controllers.pd_ee_pose import PDEEPoseController
from mani_skill.utils import gym_utils
from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_quaternion, quaternion_apply, quaternion_multiply
from mani_skill.utils.structs import Pose
from mani_skill.agents.base_agent import Keyframe
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda.panda_stick import PandaStick

UID = "hyt_panda_stick"
CONTROL_MODE = "pd_ee_delta_pose_ee"  # deltas in the end-effector frame
POS_SCALE = 0.1  # metres per unit action
ROT_SCALE = 0.1  # radians per unit action
# Arm joints that put the tool tip about 0.25 m above the table at x = -0.15, pointing down:
# a start pose above the workspace, like ClevrSkills' xArm rest pose (found once with the
# controller's own IK; any nearby pose works).
HOME_QPOS = np.array([0.0, -0.3747, 0.0, -2.5497, 0.0, 2.1751, 0.7854])
BASE_POSE = sapien.Pose(p=[-0.562, 0.0, 0.0])  # ClevrSkills' robot base position, facing +x


class EEFramePoseController(PDEEPoseController):
    """Delta pose in the tool frame: p' = p + R dp, R' = R exp(dr), dr an axis-angle vector."""

    def _clip_and_scale_action(self, action: torch.Tensor) -> torch.Tensor:
        pos = gym_utils.clip_and_scale_action(action[:, :3], self.action_space_low[:3], self.action_space_high[:3])
        rot = action[:, 3:].clone()
        norm = torch.linalg.norm(rot, axis=1)
        rot[norm > 1] = rot[norm > 1] / norm[norm > 1, None]  # clip the turn by its norm, keep its axis
        return torch.hstack([pos, rot * ROT_SCALE])

    def compute_target_pose(self, prev_ee_pose_at_base: Pose, action: torch.Tensor) -> Pose:
        q0 = prev_ee_pose_at_base.q
        p = prev_ee_pose_at_base.p + quaternion_apply(q0, action[:, 0:3])
        q = quaternion_multiply(q0, axis_angle_to_quaternion(action[:, 3:6]))
        return Pose.create_from_pq(p, q)


@dataclass
class EEFramePoseControllerConfig(PDEEPoseControllerConfig):
    controller_cls = EEFramePoseController


@register_agent(override=True)
class HytPandaStick(PandaStick):
    """Panda stick whose end-effector delta controller works in the tool frame."""

    uid = UID
    keyframes = dict(home=Keyframe(qpos=HOME_QPOS, pose=BASE_POSE))

    @property
    def _controller_configs(self):
        configs = super()._controller_configs
        ee_frame = EEFramePoseControllerConfig(
            joint_names=self.arm_joint_names,
            pos_lower=-POS_SCALE,
            pos_upper=POS_SCALE,
            rot_lower=-ROT_SCALE,
            rot_upper=ROT_SCALE,
            stiffness=self.arm_stiffness,
            damping=self.arm_damping,
            force_limit=self.arm_force_limit,
            ee_link=self.ee_link_name,
            urdf_path=self.urdf_path,
            frame="body_translation:body_aligned_body_rotation",
        )
        configs[CONTROL_MODE] = dict(arm=deepcopy(ee_frame))
        return configs
