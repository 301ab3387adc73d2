"""LIBERO's own frame columns (the paper's CoT parts), after the common ones of schemas/frame.json.

Order matters: it is the order of the columns in the Parquet files."""

from __future__ import annotations

from annotate.labels.objects import BOX_FIELDS, POSITION_FIELDS
from annotate.shards.schema import FieldSpec

COLUMNS: tuple[FieldSpec, ...] = (
    FieldSpec("observation.images.wrist", "image", optional=True,
              description="LIBERO: the eye-in-hand camera frame at this step as a JPEG, in the orientation of observation.images.base (--image-orientation). Absent with --images none."),
    FieldSpec("plan", "string",
              description="LIBERO: the episode's plan, its subtasks in order joined by ', ' (the CoT's PLAN)."),
    *BOX_FIELDS,
    FieldSpec("subtask_reasoning", "string",
              description="LIBERO: why the current subtask comes now (the CoT's SUBTASK REASONING), from the planner."),
    FieldSpec("gripper_pixel", "int64[2]",
              description="LIBERO: [u, v] = (column, row) of the grip site projected into observation.images.base, clipped into the image (the CoT's GRIPPER POSITION)."),
    FieldSpec("nearest_object", "string",
              description="LIBERO: the object whose geometry is nearest the grip site at this step (what the paper's step-to-subtask prompt lists)."),
    FieldSpec("motion_primitive", "string",
              description="LIBERO: the step's motion primitive as the CoT's MOVE says it: 'move ' + the direction over --motion-horizon steps, ', close gripper' / ', open gripper' while the fingers close / open, 'stop' when nothing moves."),
    *POSITION_FIELDS,
)
