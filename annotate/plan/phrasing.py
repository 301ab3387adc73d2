"""Subtask wording for LIBERO goals, shared by the grounded planner and the scripted policy.

Objects are spoken of by their category (akita_black_bowl_1 -> "akita black bowl"); goal
regions by what they are on the fixture (wooden_cabinet_1_top_region -> "the top drawer of the
wooden cabinet"). The same goal always gives the same subtasks, so the scripted demos' ground
truth and the planner's output can be compared subtask by subtask.
"""

from __future__ import annotations

import re

from annotate.formats.bddl import Task, resolve_region

_TRAILING_INDEX = re.compile(r"_\d+$")
_DRAWER_REGIONS = {"top_region": "top drawer", "middle_region": "middle drawer", "bottom_region": "bottom drawer"}
_SIDE_REGIONS = {"top_side": "top", "left_region": "left side", "right_region": "right side"}
_INSIDE_REGIONS = {"heating_region", "contain_region", "cook_region", "back_contain_region", "front_contain_region"}


def object_words(task: Task, name: str) -> str:
    """'akita_black_bowl_1' -> 'akita black bowl' (the category, or the name without its index)."""
    category = task.category(name) or _TRAILING_INDEX.sub("", name)
    return category.replace("_", " ")


def place_words(task: Task, target: str) -> str:
    """The noun phrase of a goal target: an object, or a region of a fixture or of the table."""
    owner, region = resolve_region(task, target)
    owner_words = object_words(task, owner)
    if region is None:
        return f"the {owner_words}"
    if region in _DRAWER_REGIONS and "cabinet" in owner_words:
        return f"the {_DRAWER_REGIONS[region]} of the {owner_words}"
    if region in _SIDE_REGIONS:
        return f"the {_SIDE_REGIONS[region]} of the {owner_words}"
    if region in _INSIDE_REGIONS or region == "top_region":
        return f"the {owner_words}"
    if task.fixtures.get(owner) in ("table",) or owner.endswith("table"):
        words = region.removesuffix("_region").replace("_", " ")
        return f"the {words} area"
    return f"the {region.removesuffix('_region').replace('_', ' ')} of the {owner_words}"


def relation_words(relation: str, target_words: str) -> str:
    return f"{'in' if relation == 'In' else 'on'} {target_words}"


def pick_and_place(task: Task, obj: str, target: str, relation: str) -> list[tuple[str, str]]:
    """(text, kind) of the four subtasks of On/In(obj, target)."""
    o = object_words(task, obj)
    t = place_words(task, target)
    return [
        (f"move to the {o}", "move"),
        (f"pick up the {o}", "pick"),
        (f"carry the {o} to {t}", "carry"),
        (f"place the {o} {relation_words(relation, t)}", "place"),
    ]


def open_with_handle(task: Task, target: str) -> list[tuple[str, str]]:
    """Open(drawer region): grasp the handle, pull, let go."""
    t = place_words(task, target)
    return [
        (f"move to the handle of {t}", "move"),
        (f"grasp the handle of {t}", "pick"),
        (f"pull {t} open", "carry"),
        ("release the handle", "release"),
    ]


def push_closed(task: Task, target: str) -> list[tuple[str, str]]:
    t = place_words(task, target)
    return [(f"move to the front of {t}", "move"), (f"push {t} closed", "push")]


def turn(task: Task, target: str, on: bool) -> list[tuple[str, str]]:
    t = place_words(task, target)
    return [(f"move to the knob of {t}", "move"), (f"turn {'on' if on else 'off'} {t}", "turn")]


def subtasks_for(task: Task, pred: tuple[str, ...], grasped: bool) -> list[tuple[str, str]]:
    """The subtasks of one goal predicate; `grasped` says whether the episode grasps for it
    (a drawer can be opened by its handle or pushed, a knob is turned by contact)."""
    name = pred[0]
    if name in ("On", "In") and len(pred) == 3:
        return pick_and_place(task, pred[1], pred[2], name)
    if name == "Open" and len(pred) == 2:
        return open_with_handle(task, pred[1]) if grasped else [(f"move to {place_words(task, pred[1])}", "move"), (f"push {place_words(task, pred[1])} open", "push")]
    if name == "Close" and len(pred) == 2:
        return push_closed(task, pred[1]) if not grasped else [(f"move to the handle of {place_words(task, pred[1])}", "move"), (f"grasp the handle of {place_words(task, pred[1])}", "pick"), (f"push {place_words(task, pred[1])} closed", "carry"), ("release the handle", "release")]
    if name in ("TurnOn", "TurnOff") and len(pred) == 2:
        return turn(task, pred[1], on=name == "TurnOn")
    raise ValueError(f"no subtasks for the goal predicate ({' '.join(pred)})")
