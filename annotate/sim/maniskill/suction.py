"""A suction cup on the stick's tip: a SAPIEN drive with every limit locked, made and unmade.

ManiSkill3 has no vacuum gripper. ClevrSkills' VacuumController grasps an object when suction is
on and a cup touches it; here the same rule holds for the single cup at the tool tip: when the
last action asked for suction and the tip rests on an object's top face (in contact, inside the
face, within a few millimetres of its height), a drive joins tip and object with its linear
limits at zero, its cone and twist limits at zero and a stiff angular drive to that pose, so the
object moves rigidly with the tool;
when suction turns off the drive is removed and the object falls free. The drive anchors the tip
a millimetre above the face, which keeps the two from pressing into each other while held.

ManiSkill's env state does not include this drive, so the cup keeps its own state (on, holding
what) and the recorder writes it per step (vacuum_on, vacuum_grasping, vacuum_ready).
"""

from __future__ import annotations

import numpy as np
import sapien

from annotate.sim.maniskill.world import World

TOUCH_Z = 0.004  # the tip is on a face when within this height of it (metres)
TOUCH_EDGE = 0.004  # and at least this far inside the face's edge
HOLD_GAP = 0.001  # held objects hang this far below the tip
MIN_IMPULSE = 1e-7  # N*s in one substep: "in contact"
SWING_STIFFNESS, SWING_DAMPING = 1e4, 10.0  # N*m/rad, N*m*s/rad


class SuctionCup:
    def __init__(self, world: World) -> None:
        self.world = world
        self.on = False
        self.held: int | None = None
        self._drive: sapien.physx.PhysxDriveComponent | None = None

    def on_top_face(self, k: int) -> bool:
        """The tip is over object k's top face and at its height (geometry only)."""
        w = self.world
        tip = w.ee_pose()[:3]
        dxy = float(np.linalg.norm(tip[:2] - w.pos(k)[:2]))
        return dxy <= w.shapes[k].top_radius - TOUCH_EDGE and abs(tip[2] - w.top_z(k)) <= TOUCH_Z

    def touching(self, k: int) -> bool:
        """The tip rests on object k: on its top face and in physical contact with it."""
        if self.held == k:
            return True
        w = self.world
        return self.on_top_face(k) and w.contacts().between(w.tool_entity, w.entities[k]) > MIN_IMPULSE

    def ready(self) -> bool:
        """ClevrSkills' vacuum_ready for the one cup: the tip touches an object (or holds one)."""
        return self.held is not None or any(self.touching(k) for k in range(len(self.world.entities)))

    def command(self, on: bool) -> None:
        """Apply the vacuum part of an action before the physics step it belongs to."""
        self.on = on
        if not on and self.held is not None:
            self.release()
        elif on and self.held is None:
            for k in range(len(self.world.entities)):
                if self.touching(k):
                    self.attach(k)
                    break

    def attach(self, k: int) -> None:
        """Lock object k to the tip where it is now, the tip HOLD_GAP above its top face."""
        w = self.world
        tcp = w.tcp_link.entity_pose
        anchor = sapien.Pose([tcp.p[0], tcp.p[1], w.top_z(k) + HOLD_GAP], tcp.q)
        obj = w.entities[k]
        drive = w.sub_scene.create_drive(w.tcp_link.entity, sapien.Pose(), obj, obj.pose.inv() * anchor)
        drive.set_limit_x(0, 0)
        drive.set_limit_y(0, 0)
        drive.set_limit_z(0, 0)
        drive.set_limit_cone(0, 0)
        drive.set_limit_twist(0, 0)
        # A zero cone limit does not stop the swing: measured, a held cube pendulums +-2.6 mm
        # under the tip while carried. A stiff angular (slerp) drive to the locked pose holds it
        # within 0.2 mm.
        drive.set_drive_property_slerp(SWING_STIFFNESS, SWING_DAMPING)
        self._drive = drive
        self.held = k

    def release(self) -> None:
        if self._drive is not None:
            self._drive.entity.remove_component(self._drive)
        self._drive = None
        self.held = None
