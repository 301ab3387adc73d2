"""The per-object columns every source writes in one LeRobot-loadable form.

Why one form: LeRobot features have one fixed shape, so a dataset names its K objects once
(meta/info.json `names`) and every row holds one slot per object, with a mask saying which slots
mean something; readers (the report, the viewer, training code) then need one way to read boxes
and positions whatever source wrote them. The JSON string beside the arrays keeps each row's own
visible objects readable without the dataset's object list.

Columns (schemas/frame.json): `visible_objects_json`, `object_boxes` int64[K, 4], `object_visible`
bool[K] (boxes only when the source has them), `object_in_scene` bool[K], `object_positions`
float32[K, 3]; zeros wherever the mask is false.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from annotate.episode import EpisodeError
from annotate.shards.schema import FieldSpec

BOX_COLUMNS = ("visible_objects_json", "object_boxes", "object_visible")
POSITION_COLUMNS = ("object_in_scene", "object_positions")
# Slots per dataset: LeRobot stores every slot on every row, so an input that names ever more
# objects would grow every row of every episode.
MAX_DATASET_OBJECTS = 256


# The frame columns of the object layout, declared once for every source that writes them (each
# lists them in its frame_columns.py; ClevrSkills marks the box columns needs_images).
BOX_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("visible_objects_json", "string",
              description="Every object visible in observation.images.base with its box, as JSON: [{\"name\": ..., \"bbox\": [x1, y1, x2, y2]}, ...] (inclusive pixel indices in that image's orientation), named as in the dataset's object list (LIBERO: the task's BDDL, akita_black_bowl_1, plate_1, ...), in the episode's object order; '[]' when none is visible. The same boxes as object_boxes / object_visible, for readers that want only this episode's objects. LIBERO default: tight boxes of the visible pixels of a segmentation render of the replayed state; --boxes projection: projected geom boxes (looser, ignores occlusion). ClevrSkills: its projected mesh boxes (extra/actor_mesh_bbox/base_camera) scaled to --image-size, visible where the box overlaps the frame; only with --images jpeg."),
    FieldSpec("object_boxes", "int64[num_objects,4]",
              description="Per object of the dataset's object list (meta/info.json names), its box [x1, y1, x2, y2] in observation.images.base (inclusive pixel indices); [0, 0, 0, 0] where object_visible is false."),
    FieldSpec("object_visible", "bool[num_objects]",
              description="Per object of the dataset's object list, whether it is visible in observation.images.base at this step (then object_boxes holds its box)."),
)
POSITION_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("object_in_scene", "bool[num_objects]",
              description="Per object of the dataset's object list, whether the episode's scene has it (LIBERO: the task's BDDL objects and fixtures, the table aside; ClevrSkills: its actors, when extra/actors.npy gives their positions)."),
    FieldSpec("object_positions", "float32[num_objects,3]",
              description="Per object of the dataset's object list, the world position [x, y, z] (metres) at this step (LIBERO: of its root body, from the replayed state; ClevrSkills: the actor's pose in extra/actors.npy); [0, 0, 0] where object_in_scene is false."),
)


def object_slots(names: Sequence[str], objects: Sequence[str], path: Path) -> np.ndarray:
    """Where each of an episode's objects sits in the dataset's object list."""
    index = {n: k for k, n in enumerate(objects)}
    missing = [n for n in names if n not in index]
    if missing:
        raise EpisodeError(path, f"objects {missing} are not in the dataset's object list {list(objects)} "
                                 "(the episode and the list built before the run disagree)")
    return np.array([index[n] for n in names], dtype=np.int64)


def bounded_object_list(names: dict[str, None], what: str) -> tuple[str, ...]:
    """The dataset's object list in first-seen order, refused when it would be too wide."""
    if len(names) > MAX_DATASET_OBJECTS:
        raise ValueError(f"{what} name {len(names)} distinct objects, more than {MAX_DATASET_OBJECTS}; "
                         "annotate fewer demos per run (--demos) or split the input by task")
    return tuple(names)


def object_columns(names: Sequence[str], objects: Sequence[str], path: Path, num_steps: int,
                   positions: np.ndarray | None, boxes: np.ndarray | None = None,
                   visible: np.ndarray | None = None) -> dict[str, Any]:
    """The object columns of one episode.

    `names` are the episode's K_e objects, `objects` the dataset's K (a superset). `positions`
    (T, K_e, 3) world positions, or None when the episode has none (then no slot is in the
    scene). `boxes` (T, K_e, 4) inclusive pixel boxes with `visible` (T, K_e) give the box columns;
    without them the box columns are not written (a source that stores no image)."""
    slot = object_slots(names, objects, path)
    k_all = len(objects)
    in_scene = np.zeros((num_steps, k_all), dtype=bool)
    object_positions = np.zeros((num_steps, k_all, 3), dtype=np.float32)
    if positions is not None:
        in_scene[:, slot] = True
        object_positions[:, slot] = positions
    columns: dict[str, Any] = {"object_in_scene": in_scene, "object_positions": object_positions}
    if boxes is None:
        return columns
    assert visible is not None
    boxes = np.asarray(boxes, dtype=np.int64)
    object_visible = np.zeros((num_steps, k_all), dtype=bool)
    object_visible[:, slot] = visible
    object_boxes = np.zeros((num_steps, k_all, 4), dtype=np.int64)
    object_boxes[:, slot] = np.where(visible[:, :, None], boxes, 0)
    visible_json = np.empty(num_steps, dtype=object)
    for t in range(num_steps):
        visible_json[t] = json.dumps([{"name": names[k], "bbox": boxes[t, k].tolist()} for k in range(len(names))
                                      if visible[t, k]], separators=(", ", ": "))
    columns.update({"visible_objects_json": visible_json, "object_boxes": object_boxes, "object_visible": object_visible})
    return columns


def feature_names(objects: Sequence[str], with_boxes: bool) -> dict[str, list[str]]:
    """meta/info.json `names` of the object columns: the dataset's object list."""
    cols = ("object_boxes", "object_visible", *POSITION_COLUMNS) if with_boxes else POSITION_COLUMNS
    return {c: list(objects) for c in cols}
