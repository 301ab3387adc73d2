"""What the oracle, the suction cup and the success checks read from the simulator, as numpy.

ManiSkill hands out batched torch tensors; the oracle reasons about one scene in metres, so this
facade converts once per query and names things the way the solvers speak: the tool tip pose,
an object's pose, bottom and top heights, and the contact impulses of the last physics substep
(one pass over SAPIEN's contact list per control step, shared by every check of that step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien

from annotate.sim.maniskill.scene import HytClevrSkillsEnv
from annotate.sim.maniskill.shapes import SHAPES, Shape
from annotate.rotations import quat_multiply, quat_to_matrix, rotvec_between  # noqa: F401 (solvers, recorder)

GRAVITY = 9.81


@dataclass
class Contacts:
    """Total contact impulse per pair of bodies in the last substep, keyed by entity ids."""

    impulse: dict[tuple[int, int], float]
    dt: float

    def between(self, a: sapien.Entity, b: sapien.Entity) -> float:
        key = (a.per_scene_id, b.per_scene_id) if a.per_scene_id < b.per_scene_id else (b.per_scene_id, a.per_scene_id)
        return self.impulse.get(key, 0.0)

    def force(self, a: sapien.Entity, b: sapien.Entity) -> float:
        return self.between(a, b) / self.dt


class World:
    """The env's state in metres and quaternions [w, x, y, z], world frame."""

    def __init__(self, env: HytClevrSkillsEnv) -> None:
        self.env = env
        plan = env.plan
        assert plan is not None
        self.plan = plan
        self.shapes: list[Shape] = [SHAPES[o.shape] for o in plan.objects]
        self.entities: list[sapien.Entity] = [a._objs[0] for a in env.objects]
        self.bodies = [e.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent) for e in self.entities]
        self.table_entity: sapien.Entity = env.table._objs[0]
        self.tool_entity: sapien.Entity = env.agent.robot.links_map["panda_hand"]._objs[0].entity
        self.tcp_link = env.agent.tcp._objs[0]
        self.sub_scene: sapien.Scene = env.scene.sub_scenes[0]
        self.dt = 1.0 / env.sim_freq
        self.control_freq = float(env.control_freq)
        self._contacts: Contacts | None = None
        self._previous: list[np.ndarray] | None = None  # object poses one control step ago

    # --------------------------------------------------------------------- the robot
    def ee_pose(self) -> np.ndarray:
        """[x, y, z, qw, qx, qy, qz] of the tool tip (ManiSkill's panda_hand_tcp)."""
        pose = self.tcp_link.entity_pose
        return np.concatenate([pose.p, pose.q]).astype(np.float64)

    def ee_velocity(self) -> np.ndarray:
        return np.concatenate([self.tcp_link.linear_velocity, self.tcp_link.angular_velocity]).astype(np.float64)

    # --------------------------------------------------------------------- the objects
    def pose(self, k: int) -> np.ndarray:
        p = self.entities[k].pose
        return np.concatenate([p.p, p.q]).astype(np.float64)

    def pos(self, k: int) -> np.ndarray:
        return np.asarray(self.entities[k].pose.p, dtype=np.float64)

    def top_z(self, k: int) -> float:
        """Height of the object's upper face (primitives stay upright; a tilt only lowers it)."""
        return float(self.pos(k)[2] + self.shapes[k].half_height)

    def bottom_z(self, k: int) -> float:
        return float(self.pos(k)[2] - self.shapes[k].half_height)

    def velocity(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        b = self.bodies[k]
        return np.asarray(b.linear_velocity, dtype=np.float64), np.asarray(b.angular_velocity, dtype=np.float64)

    def mass(self, k: int) -> float:
        return float(self.bodies[k].mass)

    def actor_state(self, k: int) -> np.ndarray:
        """ClevrSkills' 13 numbers per actor: pos, quat [w, x, y, z], linear and angular velocity."""
        lin, ang = self.velocity(k)
        return np.concatenate([self.pose(k), lin, ang])

    def is_static(self, k: int, lin: float = 5e-3, ang: float = 0.1) -> bool:
        """Still over the last control step: mean speed and turn rate (displacement / step) small.

        A resting stack's instantaneous velocities jitter by centimetres per second and tenths of
        a radian per second under PhysX's solver while the bodies go nowhere; displacements over
        a control step do not jitter. Before the first step an object counts as still.
        """
        if self._previous is None:
            return True
        now = self.pose(k)
        before = self._previous[k]
        moved = float(np.linalg.norm(now[:3] - before[:3]))
        turned = float(np.linalg.norm(rotvec_between(before[3:], now[3:])))
        return moved * self.control_freq <= lin and turned * self.control_freq <= ang

    def tilt(self, k: int) -> float:
        """Angle between the object's up axis and the world's, radians."""
        return float(np.arccos(np.clip(quat_to_matrix(self.pose(k)[3:])[2, 2], -1.0, 1.0)))

    # --------------------------------------------------------------------- contacts
    def contacts(self) -> Contacts:
        """Contact impulses of the last substep; cached until refresh() after the next step."""
        if self._contacts is None:
            totals: dict[tuple[int, int], float] = {}
            for c in self.sub_scene.get_contacts():
                a, b = c.bodies[0].entity.per_scene_id, c.bodies[1].entity.per_scene_id
                key = (a, b) if a < b else (b, a)
                imp = float(np.linalg.norm(np.sum([p.impulse for p in c.points], axis=0))) if c.points else 0.0
                totals[key] = totals.get(key, 0.0) + imp
            self._contacts = Contacts(totals, self.dt)
        return self._contacts

    def remember(self) -> None:
        """Note where the objects are before a control step (call before every env.step)."""
        self._previous = [self.pose(k) for k in range(len(self.entities))]

    def refresh(self) -> None:
        """Forget cached contacts (call after every env.step)."""
        self._contacts = None
