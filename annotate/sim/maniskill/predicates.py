"""The tasks' success predicates, checked in the simulator like ClevrSkills checks them.

OnTop: the upper object rests on the lower one (their contact carries at least half its weight,
it does not touch the table, its bottom sits on the other's top face, it stands upright), both
are still and neither is held. NextTo (PlaceNextTo's predicate): the object rests on the table,
still and upright, inside the area on the named side of the other object, the area following
the other object wherever it is now. A stack tower is the Sequence of its OnTop predicates, all
true at once. Nothing here reads the oracle: a demo counts as a success only if the physics
says so.
"""

from __future__ import annotations

import numpy as np

from annotate.sim.maniskill.suction import SuctionCup
from annotate.sim.maniskill.tasks import TaskPlan, area_points, in_area
from annotate.sim.maniskill.world import GRAVITY, World

MAX_TILT = np.deg2rad(10)
SEAT_Z = 0.008  # bottom face within this of the support's top face
WEIGHT_SHARE = 0.5  # share of its weight a support must carry in the last substep
TOUCH_IMPULSE = 1e-6  # N*s: "touching" the table


class TaskChecks:
    def __init__(self, world: World, cup: SuctionCup, plan: TaskPlan) -> None:
        self.world = world
        self.cup = cup
        self.plan = plan

    def _weight_impulse(self, k: int) -> float:
        return self.world.mass(k) * GRAVITY * self.world.dt

    def _free_and_still(self, k: int) -> bool:
        w = self.world
        return self.cup.held != k and w.is_static(k) and w.tilt(k) <= MAX_TILT

    def on_top(self, top: int, bottom: int) -> bool:
        w = self.world
        c = w.contacts()
        if not (self._free_and_still(top) and self._free_and_still(bottom)):
            return False
        carried = c.between(w.entities[top], w.entities[bottom]) >= WEIGHT_SHARE * self._weight_impulse(top)
        off_table = c.between(w.entities[top], w.table_entity) <= TOUCH_IMPULSE
        seated = abs(w.bottom_z(top) - w.top_z(bottom)) <= SEAT_Z
        over = np.linalg.norm(w.pos(top)[:2] - w.pos(bottom)[:2]) <= w.shapes[bottom].top_radius
        return bool(carried and off_table and seated and over)

    def next_to(self, k: int, other: int, side: str) -> bool:
        w = self.world
        if not self._free_and_still(k):
            return False
        on_table = w.contacts().between(w.entities[k], w.table_entity) >= WEIGHT_SHARE * self._weight_impulse(k)
        return on_table and in_area(w.pos(k)[:2], area_points(w.pos(other)[:2], side))

    def goal_done(self, i: int) -> bool:
        k, ref = self.plan.goals[i]
        if self.plan.group == "place-next-to":
            assert self.plan.side is not None
            return self.next_to(k, ref, self.plan.side)
        return self.on_top(k, ref)

    def progress(self) -> float:
        """The share of the task's predicates that hold now (the episode's dense reward)."""
        goals = len(self.plan.goals)
        return sum(self.goal_done(i) for i in range(goals)) / goals

    def success(self) -> bool:
        return all(self.goal_done(i) for i in range(len(self.plan.goals)))

    def placement_errors_cm(self) -> list[float]:
        """Per goal: how far the object came to rest from where the oracle meant to put it."""
        w = self.world
        errors = []
        for k, ref in self.plan.goals:
            if self.plan.group == "place-next-to":
                assert self.plan.target_xy is not None
                aim = np.array(self.plan.target_xy)
            else:
                aim = w.pos(ref)[:2]  # centred on the object below
            errors.append(float(np.linalg.norm(w.pos(k)[:2] - aim) * 100))
        return errors
