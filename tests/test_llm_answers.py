"""Parsing and validating the models' answers: the shapes real models write, and arbitrary text."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from annotate.plan.llm.answers import AnswerError, literal_candidates, normalize, parse_plan, parse_starts

SUBTASKS = ["pick up the black bowl", "place the bowl on the plate"]

GEMMA_STYLE = """Here's a breakdown of the task:

```python
steps = [
    "Pick up the black bowl",
    "Place the bowl on the plate",
]
```

**Explanation:**

1. **Pick up the black bowl:** The robot must first grasp the bowl, which is the object to move.
2. **Place the bowl on the plate:** The robot carries the bowl over the plate
   and releases it there.
"""


def test_plan_from_gemma_style_markdown() -> None:
    plan = parse_plan(GEMMA_STYLE)
    assert plan.subtasks == ["Pick up the black bowl", "Place the bowl on the plate"]
    assert plan.explanations[0] == "The robot must first grasp the bowl, which is the object to move."
    assert plan.explanations[1] == "The robot carries the bowl over the plate and releases it there."


@pytest.mark.parametrize("text", [
    json.dumps({"steps": SUBTASKS, "explanations": ["grasp it", "put it down"]}),
    "<think>the bowl is left of the plate; {maybe}</think>\n" + json.dumps({"subtasks": SUBTASKS, "reasons": ["grasp it", "put it down"]}),
    "Sure! {'pick up the black bowl': 'grasp it', 'place the bowl on the plate': 'put it down'}",
    "[['pick up the black bowl', 'grasp it'], ['place the bowl on the plate', 'put it down'],]",
    '[{"step": "pick up the black bowl", "explanation": "grasp it"}, {"step": "place the bowl on the plate", "explanation": "put it down"}]',
    "Steps: [\u201cpick up the black bowl\u201d, \u201cplace the bowl on the plate\u201d]\n- grasp it\n- put it down",
    "['pick up the black bowl', 'place the bowl on the plate']\nExplanations: ['grasp it', 'put it down']",
])
def test_plan_shapes(text: str) -> None:
    plan = parse_plan(text)
    assert [normalize(s) for s in plan.subtasks] == SUBTASKS
    assert plan.explanations == ["grasp it", "put it down"]


@pytest.mark.parametrize("text, words", [
    ("", "empty"),
    ("I would first pick up the bowl and then place it.", "no Python list"),
    ("['pick up the bowl', 'place it on the plate']\n1. because", "2 steps but gives 1 explanations"),
    ("{'steps': ['grasp', 'grasp'], 'explanations': ['a', 'b']}", "repeats step 1"),
    ("{'steps': ['a', 'b', 'c', 'd', 'e', 'f', 'g', 'h', 'i', 'j', 'k', 'l', 'm'], 'explanations': "
     "['x','x','x','x','x','x','x','x','x','x','x','x','x']}", "13 steps"),
    ("['pick up the bowl', ", "no Python list"),
])
def test_plan_problems_are_named(text: str, words: str) -> None:
    with pytest.raises(AnswerError) as err:
        parse_plan(text)
    assert words in str(err.value)


def test_starts_good_and_wrapped() -> None:
    assert parse_starts('{"pick up the black bowl": 0, "place the bowl on the plate": 41}', SUBTASKS, 80) == [0, 41]
    wrapped = ("Based on the motions, the robot grasps the bowl around step 35.\n```python\n"
               "{\n  'Pick up the black bowl.': 0,\n  'place the bowl on the plate': '41',\n}\n```\nHope this helps!")
    assert parse_starts(wrapped, SUBTASKS, 80) == [0, 41]
    # A restated input mapping first, the answer last.
    restated = ('You gave me {"0-11": ["move down", "akita_black_bowl_1"]}. Answer: '
                '{"pick up the black bowl": 0, "place the bowl on the plate": "40-52"}')
    assert parse_starts(restated, SUBTASKS, 80) == [0, 40]


@pytest.mark.parametrize("answer, words", [
    ({"pick up the black bowl": 0, "place the bowl on the plate": 41, "open the drawer": 60}, "'open the drawer' is not one of the listed subtasks"),
    ({"pick up the black bowl": 0}, "no timestep for 'place the bowl on the plate'"),
    ({"pick up the black bowl": 5, "place the bowl on the plate": 41}, "must begin at step 0, not 5"),
    ({"pick up the black bowl": 0, "place the bowl on the plate": 0}, "later subtasks must begin at later timesteps"),
    ({"pick up the black bowl": 30, "place the bowl on the plate": 10}, "later subtasks must begin at later timesteps"),
    ({"pick up the black bowl": 0, "place the bowl on the plate": 80}, "outside the episode (steps 0 to 79)"),
    ({"pick up the black bowl": 0, "place the bowl on the plate": True}, "not an integer"),
    ({"pick up the black bowl": 0, "place the bowl on the plate": "soon"}, "not an integer"),
])
def test_starts_problems_are_named(answer: dict, words: str) -> None:
    with pytest.raises(AnswerError) as err:
        parse_starts(json.dumps(answer), SUBTASKS, 80)
    assert words in str(err.value)


def test_all_problems_are_gathered() -> None:
    with pytest.raises(AnswerError) as err:
        parse_starts('{"pick up the black bowl": 7, "wave": 3}', SUBTASKS, 80)
    assert len(err.value.problems) == 3  # hallucinated 'wave', missing 'place...', first not at 0


def test_answers_are_never_evaluated(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    hostile = [
        f"[__import__('pathlib').Path({str(marker)!r}).touch()]",
        f"{{'pick up the black bowl': 0, 'place the bowl on the plate': __import__('pathlib').Path({str(marker)!r}).touch()}}",
        f"[(lambda: open({str(marker)!r}, 'w'))()]",
    ]
    for text in hostile:
        with pytest.raises(AnswerError):
            parse_plan(text)
        with pytest.raises(AnswerError):
            parse_starts(text, SUBTASKS, 80)
    assert not marker.exists()


def test_huge_and_deep_inputs_are_refused_quickly() -> None:
    with pytest.raises(AnswerError):
        parse_plan("[" * 50_000 + "]" * 50_000)
    with pytest.raises(AnswerError):
        parse_starts("{'a': " + "9" * 10_000 + "}", SUBTASKS, 80)
    assert literal_candidates("x" * 300_000 + "[1]") == []  # beyond MAX_ANSWER_CHARS


# ---------------------------------------------------------------- properties

_prose = st.text(alphabet=st.characters(blacklist_characters="[]{}'\"`<>", blacklist_categories=("Cs",)), max_size=200)
_names = st.lists(st.text(alphabet="abcdefghij klmnop", min_size=1, max_size=30).map(str.strip).filter(bool),
                  min_size=1, max_size=6, unique_by=normalize)
_noisy = st.text(alphabet="[]{}()'\",:0123456789abc -\n\\`<>think/", max_size=300)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=400), _noisy, st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_arbitrary_text_only_ever_raises_answer_error(text: str) -> None:
    for parse in (lambda t: parse_plan(t), lambda t: parse_starts(t, SUBTASKS, 80)):
        try:
            result = parse(text)
        except AnswerError as exc:
            assert exc.problems and all(isinstance(p, str) and p for p in exc.problems)
        else:  # whatever is accepted satisfies the contract
            if isinstance(result, list):
                assert result[0] == 0 and all(a < b for a, b in zip(result, result[1:])) and result[-1] < 80
            else:
                assert 1 <= len(result.subtasks) == len(result.explanations)


@settings(max_examples=150, deadline=None)
@given(_names, _prose, _prose, st.booleans(), st.data())
def test_a_valid_answer_is_found_in_any_prose(names: list[str], before: str, after: str, as_json: bool,
                                              data: st.DataObject) -> None:
    length = 200
    starts = sorted(data.draw(st.sets(st.integers(1, length - 1), min_size=len(names) - 1, max_size=len(names) - 1)))
    starts = [0, *starts]
    mapping = dict(zip(names, starts))
    literal = json.dumps(mapping) if as_json else repr(mapping)
    assert parse_starts(f"{before}\n{literal}\n{after}", names, length) == starts

    explanations = [f"explanation {i}" for i in range(len(names))]
    plan_literal = json.dumps(names) if as_json else repr(names)
    prose = "\n".join(f"{i + 1}. {e}" for i, e in enumerate(explanations))
    plan = parse_plan(f"{before}\n{plan_literal}\n\n{prose}")
    assert [normalize(s) for s in plan.subtasks] == [normalize(s) for s in names]
    assert plan.explanations == explanations
