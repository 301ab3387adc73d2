"""ClevrSkills' own frame columns, after the common ones of schemas/frame.json.

Order matters: it is the order of the columns in the Parquet files."""

from __future__ import annotations

from dataclasses import replace

from annotate.labels.objects import BOX_FIELDS, POSITION_FIELDS
from annotate.shards.schema import FieldSpec

COLUMNS: tuple[FieldSpec, ...] = (
    FieldSpec("gripper_text", "string",
              description="The suction gripper's state in words (suction on/off, grasping, cups in contact), appended to the task description for the model as the paper's appendix describes."),
    FieldSpec("subtask_solver", "string",
              description="The oracle solver class that produced the subtask (Move3dSolver, PickSolver, PlaceOnActorSolver, ...), from the deepest level of the action trace."),
    # the boxes come from the base camera's projection: only with --images jpeg
    *(replace(f, needs_images=True) for f in BOX_FIELDS),
    *POSITION_FIELDS,
)
