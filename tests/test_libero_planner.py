"""Motion primitives, gripper spans, the grounded planner and the CoT, on synthetic trajectories
built like scripted demos (straight segments between waypoints, the fingers closing and opening)."""

from __future__ import annotations

import numpy as np
import pytest

from annotate.episode import EpisodeError
from annotate.labels.motion import MotionThresholds, displacement_over_horizon
from annotate.thoughts import libero_cot as cot
from annotate.plan.grounded import GroundedPlanner, final_approach, grounded_plan
from annotate.plan.contract import Plan, PlanningInput, StepEntry
from annotate.labels.primitives import gripper_spans, motion_primitives
from annotate.sources.libero.source import check_plan, infer_kind, plan_segments

BDDL = """(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite)
  (:language put the bowl on the plate and the mug on the plate)
  (:regions (middle_region (:target wooden_cabinet_1)))
  (:fixtures main_table - table wooden_cabinet_1 - wooden_cabinet)
  (:objects akita_black_bowl_1 - akita_black_bowl plate_1 - plate porcelain_mug_1 - porcelain_mug)
  (:goal (And {goal})))"""


class Track:
    """A piecewise-linear end-effector path with finger opening, recording phase starts."""

    def __init__(self, start) -> None:
        self.p = [np.asarray(start, float)]
        self.w = [0.08]
        self.marks: dict[str, int] = {}

    def mark(self, name: str) -> None:
        self.marks[name] = len(self.p) - 1

    def go(self, target, steps: int) -> None:
        a = self.p[-1]
        for i in range(1, steps + 1):
            self.p.append(a + (np.asarray(target, float) - a) * i / steps)
            self.w.append(self.w[-1])

    def grip(self, width: float, steps: int = 6) -> None:
        w0 = self.w[-1]
        for i in range(1, steps + 1):
            self.p.append(self.p[-1].copy())
            self.w.append(w0 + (width - w0) * i / steps)
        self.p.append(self.p[-1].copy())  # one still step: how a policy sees the fingers stopped
        self.w.append(width)


def pick_place(tr: Track, grasp, place) -> None:
    grasp, place = np.asarray(grasp), np.asarray(place)
    tr.mark("move")
    tr.go(grasp + [0, 0, 0.10], 12)
    tr.mark("pick")
    tr.go(grasp, 8)
    tr.grip(0.02)
    tr.mark("carry")
    tr.go(grasp + [0, 0, 0.15], 8)
    tr.go(place + [0, 0, 0.10], 14)
    tr.mark("place")
    tr.go(place, 8)
    tr.grip(0.08)
    tr.mark("released")  # a retreat belongs to the next subtask, when there is one
    tr.go(place + [0, 0, 0.10], 6)


def planning_input(tr: Track, goal: str, near: dict[str, list[float]]) -> PlanningInput:
    ee = np.array(tr.p)
    opening = np.array(tr.w)
    prims = motion_primitives(ee, opening, 5, MotionThresholds())
    distances = {name: np.linalg.norm(ee - np.asarray(pos), axis=1).tolist() for name, pos in near.items()}
    names = list(near)
    steps = [StepEntry(i, str(prims.text[i]), min(names, key=lambda n: distances[n][i])) for i in range(len(ee))]
    return PlanningInput(
        instruction="put things away", objects=names, steps=steps, goal=[],
        gripper_events=[(s.start, s.kind) for s in prims.spans],
        gripper_spans=[(s.start, s.stop, s.kind) for s in prims.spans],
        ee_positions=[tuple(p) for p in ee], distances=distances, bddl=BDDL.format(goal=goal),
    )


def test_horizon_displacement_and_primitive_words():
    ee = np.array([[0, 0, 0], [0.02, 0, 0], [0.04, 0.02, 0], [0.04, 0.02, 0], [0.04, 0.02, 0]], float)
    d = displacement_over_horizon(ee, 2)
    np.testing.assert_allclose(d[0], [0.04, 0.02, 0])
    np.testing.assert_allclose(d[-1], 0)
    opening = np.array([0.08, 0.08, 0.06, 0.03, 0.03])
    prims = motion_primitives(ee, opening, 2, MotionThresholds())
    assert [(s.start, s.stop, s.kind) for s in prims.spans] == [(1, 3, "close")]
    assert prims.text.tolist() == ["move forward left", "move forward left, close gripper", "close gripper", "stop", "stop"]
    with pytest.raises(ValueError):
        displacement_over_horizon(ee, 0)


def test_gripper_spans_ignore_jitter_and_merge_short_pauses():
    w = np.array([0.08] * 3 + [0.0801, 0.08] + [0.07, 0.06, 0.06, 0.05, 0.04] + [0.04] * 3 + [0.06, 0.08] + [0.08] * 2)
    spans = gripper_spans(w)
    assert [(s.start, s.stop, s.kind) for s in spans] == [(4, 9, "close"), (12, 14, "open")]


def test_bundled_demo_keeps_the_velocity_run_spans():
    """The shared detector gives the bundled scripted demo the spans the velocity-run detector it
    replaced found (steps of the recorded finger opening; the replayed one is the same)."""
    import h5py

    from annotate.labels.primitives import finger_opening
    from annotate.resources import resource_dir

    [file] = (resource_dir("data_samples") / "libero").rglob("*.hdf5")
    with h5py.File(file, "r") as f:
        opening = finger_opening(f["data/demo_0/obs/gripper_states"][()])
    assert [(s.start, s.stop, s.kind) for s in gripper_spans(opening)] == [(25, 37, "close"), (93, 105, "open")]


def test_a_slip_or_a_regrip_while_holding_is_no_gripper_event():
    """Fingers that give 6 mm (the object slips) or squeeze 6 mm tighter while holding never
    leave the closed state, so they are neither a release nor a second grasp."""
    w = np.array([0.079] * 5 + [0.07, 0.05, 0.03, 0.02] + [0.02] * 6 + [0.023, 0.026] + [0.026] * 6
                 + [0.023, 0.02] + [0.02] * 5 + [0.04, 0.06, 0.078] + [0.079] * 4)
    spans = [(s.start, s.stop, s.kind) for s in gripper_spans(w)]
    assert spans == [(4, 8, "close"), (29, 33, "open")]  # the velocity runs add (14, 16, "open"), (22, 24, "close")


def test_pick_and_place_subtasks_start_at_the_scripted_phases():
    tr = Track([0.0, -0.2, 0.35])
    bowl, plate = np.array([0.1, 0.1, 0.10]), np.array([0.2, -0.15, 0.12])
    pick_place(tr, bowl, plate)
    inp = planning_input(tr, "(On akita_black_bowl_1 plate_1)", {"akita_black_bowl_1": bowl, "plate_1": plate})
    plan = grounded_plan(inp)
    assert plan.subtasks == ["move to the akita black bowl", "pick up the akita black bowl",
                             "carry the akita black bowl to the plate", "place the akita black bowl on the plate"]
    want = [tr.marks[k] for k in ("move", "pick", "carry", "place")]
    assert np.max(np.abs(np.array(plan.starts) - want)) <= 1, (plan.starts, want)
    assert plan.kinds == ["move", "pick", "carry", "place"] and plan.source == "grounded"
    assert len(plan.reasoning) == 4 and "akita black bowl" in plan.reasoning[0]
    check_plan(plan, len(inp.steps), "x.hdf5")
    segs = plan_segments(plan, len(inp.steps))
    assert [s.moving for s in segs] == [True, False, True, False] and segs[-1].stop == len(inp.steps)


def test_two_predicates_follow_the_order_the_demo_chose():
    tr = Track([0.0, -0.2, 0.35])
    bowl, mug, plate = np.array([0.1, 0.1, 0.1]), np.array([-0.1, 0.2, 0.1]), np.array([0.2, -0.15, 0.12])
    pick_place(tr, mug, plate + [0, 0.05, 0])  # the mug first, though BDDL lists the bowl first
    released = tr.marks["released"]
    pick_place(tr, bowl, plate)
    inp = planning_input(tr, "(On akita_black_bowl_1 plate_1) (On porcelain_mug_1 plate_1)",
                         {"akita_black_bowl_1": bowl, "plate_1": plate, "porcelain_mug_1": mug})
    plan = grounded_plan(inp)
    assert plan.subtasks[0] == "move to the porcelain mug" and plan.subtasks[4] == "move to the akita black bowl"
    assert len(plan.starts) == 8 and plan.starts == sorted(set(plan.starts))
    assert abs(plan.starts[4] - released) <= 1  # the second move starts when the first release ends


def test_drawer_opened_by_its_handle_and_missing_evidence():
    tr = Track([0.0, -0.2, 0.35])
    handle = np.array([0.15, -0.25, 0.2])
    tr.go(handle + [0.10, 0, 0], 12)
    tr.mark("grasp")
    tr.go(handle, 8)
    tr.grip(0.02)
    tr.mark("pull")
    tr.go(handle + [0.15, 0, 0], 12)
    tr.mark("release")
    tr.grip(0.08)
    tr.go(handle + [0.25, 0, 0.05], 6)
    inp = planning_input(tr, "(Open wooden_cabinet_1_middle_region)",
                         {"wooden_cabinet_1": handle, "wooden_cabinet_1_cabinet_middle": handle})
    plan = grounded_plan(inp)
    assert plan.subtasks[1] == "grasp the handle of the middle drawer of the wooden cabinet"
    assert np.max(np.abs(np.array(plan.starts[1:]) - [tr.marks["grasp"], tr.marks["pull"], tr.marks["release"]])) <= 1
    # A goal the episode shows no evidence of still yields a valid plan, with a note.
    inp2 = planning_input(tr, "(On porcelain_mug_1 plate_1)", {"porcelain_mug_1": [1, 1, 1], "plate_1": [2, 2, 2]})
    plan2 = GroundedPlanner().plan(inp2)
    check_plan(plan2, len(inp2.steps), "x.hdf5")
    assert plan2.starts[0] == 0


def test_final_approach_starts_above_the_grasp_point():
    ee = np.array([[0, 0, 0.3], [0.05, 0, 0.25], [0.1, 0, 0.2], [0.1, 0, 0.15], [0.1, 0, 0.1]])
    assert final_approach(ee, ee[-1], 0, 4) == 2
    assert final_approach(ee, ee[-1], 3, 3) == 3


def test_invalid_plans_are_refused_and_kinds_are_inferred():
    bad = Plan(subtasks=["a", "b"], starts=[0, 0], reasoning=["x", "y"], source="llm")
    with pytest.raises(EpisodeError, match="strictly increasing"):
        check_plan(bad, 10, "f.hdf5")
    with pytest.raises(EpisodeError, match="1 reasonings"):
        check_plan(Plan(["a", "b"], [0, 3], ["x"], "llm"), 10, "f.hdf5")
    assert [infer_kind(s) for s in ("locate the cabinet", "grasp the bowl", "open the drawer", "place it")] == ["move", "pick", "move", "place"]


def test_cot_is_in_the_papers_order_and_form():
    boxes = np.array([[138, 139, 140, 150], [0, 0, 1, 1], [99, 171, 141, 196]])
    text = cot.compose(cot.plan_text(["locate the cabinet", "open the drawer"]),
                       cot.visible_objects_text(["akita_black_bowl_1", "hidden_1", "plate_1"], boxes, np.array([True, False, True])),
                       "the robot needs to move", "locate the cabinet", "move left", [106, 149])
    assert text.splitlines() == [
        "PLAN: locate the cabinet, open the drawer",
        "VISIBLE OBJECTS: akita_black_bowl_1: [138,139,140,150], plate_1: [99,171,141,196]",
        "SUBTASK REASONING: the robot needs to move",
        "SUBTASK: locate the cabinet",
        "MOVE: move left",
        "GRIPPER POSITION: [106, 149]",
    ]
