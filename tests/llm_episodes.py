"""Hand-built LIBERO-like planning inputs and a small stand-in for the grounded planner.

The episodes mimic what the LIBERO source extracts from a replayed demo: the instruction, the
scene's object names, one (motion, nearest object) entry per timestep as ECoT-style primitives,
the BDDL goal predicates and the gripper events. `events_fallback` splits an episode at its
gripper events, like a (much simpler) grounded planner; it is module-level so planners that use
it pickle into worker processes.
"""

from __future__ import annotations

from annotate.plan.contract import Plan, PlanningInput, StepEntry

GOAL_SCENE = ["akita_black_bowl_1", "plate_1", "wooden_cabinet_1", "flat_stove_1", "wine_bottle_1",
              "cream_cheese_1", "wine_rack_1"]


def make_episode(instruction: str, objects: list[str], runs: list[tuple[str, str, int]],
                 goal: list[tuple[str, ...]]) -> PlanningInput:
    """`runs`: (motion, nearest object, number of timesteps) in order."""
    steps: list[StepEntry] = []
    events: list[tuple[int, str]] = []
    for motion, nearest, n in runs:
        if motion in ("close gripper", "open gripper"):
            events.append((len(steps), motion.split()[0]))
        for _ in range(n):
            steps.append(StepEntry(len(steps), motion, nearest))
    return PlanningInput(instruction, list(objects), steps, goal, events)


def bowl_on_plate() -> PlanningInput:
    bowl, plate = "akita_black_bowl_1", "plate_1"
    return make_episode("put the bowl on the plate", GOAL_SCENE, [
        ("move forward down", bowl, 24), ("move down", bowl, 6), ("close gripper", bowl, 5), ("move up", bowl, 10),
        ("move left", plate, 20), ("move left down", plate, 8), ("open gripper", plate, 5), ("move up", plate, 10),
    ], [("On", bowl, plate)])


def open_drawer() -> PlanningInput:
    cabinet = "wooden_cabinet_1"
    return make_episode("open the middle drawer of the cabinet", GOAL_SCENE, [
        ("move left", cabinet, 18), ("move down", cabinet, 9), ("close gripper", cabinet, 4),
        ("move backward", cabinet, 22), ("open gripper", cabinet, 4), ("stop", cabinet, 3),
    ], [("Open", "wooden_cabinet_1_middle_region")])


def soup_and_sauce() -> PlanningInput:
    """A LIBERO-10-style two-part task with jittery motions: many short runs, ~330 steps."""
    soup, sauce, basket = "alphabet_soup_1", "tomato_sauce_1", "basket_1"
    runs: list[tuple[str, str, int]] = []
    for obj in (soup, sauce):
        for i in range(12):
            runs.append(("move forward" if i % 2 else "move forward left", obj, 3))
        runs += [("move down", obj, 5), ("close gripper", obj, 4), ("move up", obj, 8)]
        for i in range(10):
            runs.append(("move right" if i % 2 else "move right up", basket, 4))
        runs += [("move down", basket, 5), ("open gripper", basket, 4), ("move up", basket, 6)]
    return make_episode("put both the alphabet soup and the tomato sauce in the basket",
                        [soup, sauce, basket, "cream_cheese_1", "ketchup_1", "milk_1"], runs,
                        [("In", soup, "basket_1_contain_region"), ("In", sauce, "basket_1_contain_region")])


def events_fallback(inp: PlanningInput) -> Plan:
    """Subtasks split at the gripper events: reach, then one subtask after each event."""
    starts = [0] + [s for s, _ in inp.gripper_events if 0 < s < len(inp.steps)]
    starts = sorted(set(starts))
    subtasks = [f"phase {i + 1} of {inp.instruction}" for i in range(len(starts))]
    reasoning = ["the gripper state changes here" for _ in starts]
    return Plan(subtasks, starts, reasoning, source="grounded", provenance={"grounded_rule": "gripper events"})


def refusing_fallback(inp: PlanningInput) -> Plan:
    from annotate.episode import EpisodeError

    raise EpisodeError("demo.hdf5", f"the grounded planner cannot plan '{inp.instruction}'")


def check_plan(plan: Plan, inp: PlanningInput) -> None:
    """The Plan invariants of annotate/plan/contract.py."""
    n = len(plan.subtasks)
    assert n >= 1 and len(plan.starts) == n and len(plan.reasoning) == n
    assert plan.starts[0] == 0
    assert all(a < b for a, b in zip(plan.starts, plan.starts[1:]))
    assert plan.starts[-1] < len(inp.steps)
    assert all(isinstance(r, str) and r for r in plan.reasoning)
