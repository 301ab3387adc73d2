"""What a dataset can show, decided from its Arrow schema and meta/info.json, never its source.

Sources differ in which optional columns they write (ClevrSkills: no boxes, a suction gripper;
LIBERO: a `gripper_pixel`, `plan`; teleop: a gripper opening), so the
viewer looks at column types and state entry names instead of asking which source wrote the
data. A new source with the same conventions shows up without a change here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pyarrow as pa

from annotate.report.columns import BOX_COLUMNS, POINT_COLUMNS, ObjectLayout, object_layout
from annotate.viz.dataset import ViewDataset

BASE_IMAGE = "observation.images.base"
GRIPPER_PIXEL = "gripper_pixel"
# Shown in their own panels, not in the labels document.
_OWN_PANEL_TEXT = ("thought", "task_prompt")
_GRIPPER_WORDS = ("gripper", "vacuum", "suction")


@dataclass(frozen=True)
class ViewColumns:
    """The columns of one dataset that each part of the view is drawn from."""

    images: tuple[str, ...]  # struct{bytes, path} columns; the first is the one boxes refer to
    boxes: tuple[str, ...]  # the boxes column (any form of annotate.report.columns), pixels of images[0]
    gripper_pixel: str | None  # [u, v] pixels of images[0]
    ee_xyz: tuple[int, int, int] | None  # indices of x, y, z in observation.state
    gripper_scalars: tuple[tuple[str, int], ...]  # (state entry name, index) of gripper / suction state
    gripper_columns: tuple[str, ...]  # scalar columns about the gripper (teleop: gripper_closed)
    texts: tuple[str, ...]  # string columns listed per frame in the labels document
    has_motion: bool  # a float[3] `motion` column: the displacement to the subtask's end
    has_timestamp: bool
    points: str | None = None  # named world positions of objects (object_positions), in any storage form
    objects: ObjectLayout = field(default_factory=ObjectLayout)  # how to read boxes and points

    @property
    def camera(self) -> str | None:
        return self.images[0] if self.images else None


def view_columns(dataset: ViewDataset) -> ViewColumns:
    schema = dataset.schema
    images = sorted((f.name for f in schema if is_image_type(f.type)), key=lambda n: (n != BASE_IMAGE, n))
    objects = object_layout(schema, dataset.info)
    boxes = (objects.box_column,) if images and objects.box_column else ()
    pixel = schema.field(GRIPPER_PIXEL) if GRIPPER_PIXEL in schema.names else None
    gripper_pixel = GRIPPER_PIXEL if images and pixel is not None and _is_vector(pixel.type, 2) else None

    state_type = schema.field("observation.state").type
    state_dim = state_type.list_size if pa.types.is_fixed_size_list(state_type) else 0
    names = dataset.feature_names("observation.state") or []
    if len(names) != state_dim:
        names = []
    lower = [n.lower() for n in names]
    if all(axis in lower for axis in ("x", "y", "z")):
        ee_xyz: tuple[int, int, int] | None = (lower.index("x"), lower.index("y"), lower.index("z"))
    else:
        ee_xyz = (0, 1, 2) if state_dim >= 3 else None
    gripper = tuple((n, i) for i, n in enumerate(names) if _about_gripper(n))
    gripper_columns = tuple(f.name for f in schema if _about_gripper(f.name) and _is_scalar(f.type))

    stored = objects.columns | set(BOX_COLUMNS) | set(POINT_COLUMNS)  # boxes / positions are drawn, not listed
    texts = tuple(f.name for f in schema if pa.types.is_string(f.type) and f.name not in _OWN_PANEL_TEXT
                  and f.name not in stored)
    motion = schema.field("motion") if "motion" in schema.names else None
    return ViewColumns(
        images=tuple(images), boxes=boxes, gripper_pixel=gripper_pixel, ee_xyz=ee_xyz,
        gripper_scalars=gripper, gripper_columns=gripper_columns, texts=texts,
        has_motion=motion is not None and _is_vector(motion.type, 3),
        has_timestamp="timestamp" in schema.names, points=objects.point_column, objects=objects,
    )


def is_image_type(t: pa.DataType) -> bool:
    """The Hugging Face / LeRobot image convention: struct{bytes: binary, path: string}."""
    return pa.types.is_struct(t) and {f.name for f in t} >= {"bytes", "path"} and pa.types.is_binary(t.field("bytes").type)


def _about_gripper(name: str) -> bool:
    return any(word in name.lower() for word in _GRIPPER_WORDS)


def _is_scalar(t: pa.DataType) -> bool:
    return pa.types.is_boolean(t) or pa.types.is_integer(t) or pa.types.is_floating(t)


def _is_vector(t: pa.DataType, size: int) -> bool:
    return pa.types.is_fixed_size_list(t) and t.list_size == size and (
        pa.types.is_integer(t.value_type) or pa.types.is_floating(t.value_type))
