"""Oracle subtasks: segment boundaries, solver classes and texts recovered from the trace."""

import pytest

from annotate.synth import clevrskills_kinematic as kinematic
from annotate.formats.clevrskills import read_episode, write_episode
from annotate.sources.clevrskills.oracle import describe, oracle_segments, resolve_placeholders


@pytest.mark.parametrize("group,n", [("place-next-to", 2), ("place-on-top", 3), ("stack-tower", 4)])
def test_segments_equal_the_oracles_own_record(tmp_path, group, n):
    ep, truth = kinematic.make_episode(group, n, seed=3, video_size=None)
    folder = write_episode(tmp_path / "traj_3", ep)
    segments = oracle_segments(read_episode(folder).trace)
    assert [(s.start, s.stop, s.label, s.moving) for s in segments] == truth
    # segments tile the episode
    assert segments[0].start == 0 and segments[-1].stop == ep.num_steps
    assert all(a.stop == b.start for a, b in zip(segments, segments[1:]))


def test_stack_tower_subtask_sequence():
    ep, _ = kinematic.make_episode("stack-tower", 3, seed=11, video_size=None)
    kinds = [s.kind for s in oracle_segments(ep.trace)]
    assert kinds == ["move", "pick", "carry", "place", "release"] * 2 + ["done"]


def test_texts_follow_the_papers_thoughts():
    ep, _ = kinematic.make_episode("place-next-to", 2, seed=4, video_size=None)
    segs = oracle_segments(ep.trace)
    prompt = resolve_placeholders(ep.info["prompts"][0])
    # "Pick and place orange cube left of blue cylinder" -> actor, side, other
    actor = segs[1].text.removeprefix("pick up the ")
    side = next(s for s in ("left of", "right of", "in front of", "behind") if s in prompt)
    other = prompt.split(side)[1].strip()
    assert segs[0].text == f"move to the {actor}"
    assert segs[1].text == f"pick up the {actor}"
    assert segs[2].text == f"carry the {actor} to the area {side} the {other}"
    assert segs[3].text == f"place the {actor} {side} the {other}"
    assert segs[4].text == f"release the {actor}"
    assert segs[5].text == "stay still, the task is done"
    assert [s.moving for s in segs] == [True, False, True, False, False, False]


def test_real_clevrskills_state_shapes():
    """Field forms as ClevrSkills' solvers write them (placeholders, (name, id) tuples)."""
    top = {"solver_class": "Solver", "solver_random_id": 1, "prompts": ["Pick and place {obj:red cube_51} on {obj:green bowl_12}"]}
    pmp = {"solver_class": "PickMove3dPlaceSolver", "solver_random_id": 2, "actor": ("red cube", 51),
           "target_actor": ("green bowl", 12), "target_pose": None, "target_pose_name": None}
    move = {"solver_class": "Move3dSolver", "solver_random_id": 3, "target_pose_name": "{obj:red cube_51}",
            "vacuum": False, "grasped_actors": []}
    carry = {"solver_class": "Move3dSolver", "solver_random_id": 4, "target_pose_name": "{obj:green bowl_12}",
             "vacuum": True, "grasped_actors": [("red cube", 51)]}
    place = {"solver_class": "PlaceOnActorSolver", "solver_random_id": 5, "actor": ("red cube", 51),
             "target_actor": ("green bowl", 12)}
    assert describe([top, pmp, move]).text == "move to the red cube"
    assert describe([top, pmp, carry]).text == "carry the red cube to the green bowl"
    assert describe([top, pmp, place]).text == "place the red cube on the green bowl"
    assert describe([top, pmp, {"solver_class": "PickSolver", "solver_random_id": 6, "actor": ("red cube", 51)}]).text == "pick up the red cube"
    push = describe([top, {"solver_class": "PushSolver", "solver_random_id": 7, "actor": ("red cube", 51)}])
    assert push.kind == "other" and push.text == "push the red cube" and not push.moving


def test_new_instance_of_same_solver_starts_a_new_subtask():
    base = {"solver_class": "Solver", "solver_random_id": 1}
    a = {"solver_class": "Move3dSolver", "solver_random_id": 10, "target_pose_name": "{obj:red cube_1}"}
    b = dict(a, solver_random_id=11)
    segs = oracle_segments([[base, a], [base, a], [base, b], [base, b], [base, b]])
    assert [(s.start, s.stop) for s in segs] == [(0, 2), (2, 5)]
    assert segs[0].text == segs[1].text == "move to the red cube"


def test_placeholders():
    tex = {"red cube_51": ["marble", [1, 0, 0]]}
    assert resolve_placeholders("Place {obj:red cube_51} on {obj:big_blue bowl_7}") == "Place red cube on big_blue bowl"
    assert resolve_placeholders("object with {tex:red cube_51} texture", tex) == "object with marble texture"
    assert resolve_placeholders("as in {ks:keystep_2}") == "as in keystep 2"
