"""The LIBERO columns of the frame schema, and list-typed columns (boxes, points) through the writer."""

from __future__ import annotations

import pyarrow as pa

from annotate.dataset import to_arrow
from annotate.schema import BOXES_TYPE, POINTS_TYPE, frame_schema
from annotate.sources.libero.source import LiberoOptions, source_spec


def test_boxes_and_points_of_varying_length_convert_per_row():
    # Foundation fix: rows of struct lists used to go through np.asarray, which fails on
    # ragged rows and on equal-length rows alike.
    rows = [[{"name": "plate_1", "bbox": [1, 2, 3, 4]}], [],
            [{"name": "a", "bbox": [0, 0, 1, 1]}, {"name": "b", "bbox": [5, 6, 7, 8]}]]
    arr = to_arrow(rows, pa.field("visible_objects", BOXES_TYPE))
    assert arr.type == BOXES_TYPE and arr.to_pylist() == rows
    same = to_arrow(rows[:1] * 3, pa.field("visible_objects", BOXES_TYPE))
    assert len(same) == 3
    pts = to_arrow([[{"name": "bowl_1", "xyz": [0.5, -0.25, 1.0]}]], pa.field("object_positions", POINTS_TYPE))
    assert pts.to_pylist() == [[{"name": "bowl_1", "xyz": [0.5, -0.25, 1.0]}]]


def test_libero_schema_has_the_cot_parts_and_only_libero_writes_them():
    schema = source_spec(LiberoOptions(images="none")).schema()
    for name in ("plan", "visible_objects", "subtask_reasoning", "gripper_pixel", "nearest_object",
                 "motion_primitive", "object_positions", "thought", "subtask", "move", "motion"):
        assert name in schema.names
    assert schema.field("gripper_pixel").type == pa.list_(pa.int32(), 2)
    assert "observation.images.wrist" not in schema.names
    with_images = source_spec(LiberoOptions(images="jpeg", image_size=128)).schema()
    assert {"observation.images.base", "observation.images.wrist"} <= set(with_images.names)
    clevr = frame_schema().arrow_schema("clevrskills", {"state_dim": 9, "action_dim": 7}, True)
    assert "visible_objects" not in clevr.names and "observation.images.wrist" not in clevr.names
