"""The paper's LIBERO chain of thought, one per step, from the step's labels.

PLAN, VISIBLE OBJECTS, SUBTASK REASONING, SUBTASK, MOVE, GRIPPER POSITION, in that order and
form (prompts/libero/cot.j2). Boxes read `name: [x1,y1,x2,y2]` and the gripper `[u, v]` as in
the paper's example; both are pixels of the image stored beside them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from annotate.thoughts.templates import environment


def plan_text(subtasks: Sequence[str]) -> str:
    return ", ".join(subtasks)


def visible_objects_text(names: Sequence[str], boxes: np.ndarray, visible: np.ndarray) -> str:
    """'akita_black_bowl_1: [58,47,74,60], plate_1: [87,25,110,42]' for one step."""
    return ", ".join(f"{names[k]}: [{b[0]},{b[1]},{b[2]},{b[3]}]" for k, b in enumerate(boxes.tolist()) if visible[k])


def compose(plan: str, objects: str, reasoning: str, subtask: str, move: str, gripper: Sequence[int]) -> str:
    return environment().get_template("libero/cot.j2").render(
        plan=plan, objects=objects, reasoning=reasoning, subtask=subtask, move=move, gripper=list(gripper)
    ).strip()
