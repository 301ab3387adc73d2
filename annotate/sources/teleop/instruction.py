"""Parsing the paper's teleop task form: "place the {obj1} {position} the {obj2}".

The keyframe heuristic only makes sense for a single pick-and-place, so the instruction must name
the object to pick (obj1), the spatial relation (position) and the reference object (obj2): the
subtask texts are built from those three parts. Anything else is refused with the reason, rather
than guessed at.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# Longest first, so "in front of" wins over "in" and "to the left of" over "left of".
POSITIONS: tuple[str, ...] = (
    "to the left of", "to the right of", "in front of", "on top of", "left of", "right of",
    "next to", "behind", "inside", "into", "onto", "beside", "near", "above", "below", "under",
    "on", "in",
)
VERBS: tuple[str, ...] = ("place", "put")

_PATTERN = re.compile(
    r"^(?:please\s+)?(?P<verb>" + "|".join(VERBS) + r")\s+(?:the\s+)?(?P<obj1>\S.*?)\s+"
    r"(?P<position>" + "|".join(re.escape(p) for p in POSITIONS) + r")\s+(?:the\s+)?(?P<obj2>\S.*?)$",
    re.IGNORECASE,
)


class InstructionError(ValueError):
    """The task text is not a single 'place the X <position> the Y' instruction."""


@dataclass(frozen=True)
class PlaceInstruction:
    obj1: str
    position: str
    obj2: str


def parse_instruction(task: str) -> PlaceInstruction:
    """Split a teleop task into (obj1, position, obj2); raise InstructionError with the reason."""
    text = " ".join(task.strip().rstrip(".!").split())
    m = _PATTERN.match(text)
    if m is None:
        raise InstructionError(
            f"task {task!r} is not of the form 'place the {{obj1}} {{position}} the {{obj2}}' "
            f"(verbs: {', '.join(VERBS)}; positions: {', '.join(POSITIONS)})"
        )
    obj1, obj2 = m.group("obj1").strip(), m.group("obj2").strip()
    if obj1.lower() in ("the", "a") or obj2.lower() in ("the", "a"):
        raise InstructionError(f"task {task!r}: an object name is missing")
    return PlaceInstruction(obj1=obj1.lower(), position=m.group("position").lower(), obj2=obj2.lower())
