"""Boxes and object positions, whatever form a dataset stores them in.

Today's datasets store `visible_objects` as list<struct{name, bbox[4]}> and `object_positions`
as list<struct{name, xyz[3]}>; LeRobot-loadable datasets store them as a JSON string feature
(the same list, serialised) beside fixed-shape arrays. Both the report and the viewer read them
only through these functions, so a change of storage is a change here and nowhere else.
Everything is validated: a malformed entry is dropped, never trusted.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import pyarrow as pa

BOX_COLUMNS = ("visible_objects_json", "visible_objects")
POINT_COLUMNS = ("object_positions",)
_MAX_ITEMS = 256  # objects per frame: more is not a scene, it is an attack on memory


@dataclass(frozen=True)
class Box:
    """An inclusive pixel box [x1, y1, x2, y2] (the object covers columns x1..x2, rows y1..y2)."""

    name: str
    x1: float
    y1: float
    x2: float
    y2: float

    @property
    def degenerate(self) -> bool:
        """A point or a line: what a renderer draws with zero area."""
        return self.x2 <= self.x1 or self.y2 <= self.y1

    @property
    def pixels(self) -> float:
        return max(self.x2 - self.x1 + 1, 0) * max(self.y2 - self.y1 + 1, 0)


@dataclass(frozen=True)
class Point:
    name: str
    xyz: tuple[float, float, float]


def is_json_string(t: pa.DataType) -> bool:
    return pa.types.is_string(t) or pa.types.is_large_string(t)


def box_column(schema: pa.Schema) -> str | None:
    """The boxes column of a dataset (struct list or JSON string form), if it has one."""
    from annotate.viz.columns import is_boxes_type

    for name in BOX_COLUMNS:
        if name in schema.names and (is_boxes_type(schema.field(name).type) or is_json_string(schema.field(name).type)):
            return name
    return None


def point_column(schema: pa.Schema) -> str | None:
    for name in POINT_COLUMNS:
        if name in schema.names:
            return name
    return None


def _items(value: Any) -> list[Any]:
    if value is None:
        return []
    if isinstance(value, (str, bytes)):
        try:
            value = json.loads(value) if value else []
        except (json.JSONDecodeError, UnicodeDecodeError):
            return []
    return list(value[:_MAX_ITEMS]) if isinstance(value, list) else []


def _numbers(value: Any, size: int) -> tuple[float, ...] | None:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        return None
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return None
    return out if all(math.isfinite(v) for v in out) else None


def frame_boxes(value: Any) -> list[Box]:
    """The boxes of one frame, from a list of {name, bbox} or its JSON string."""
    out = []
    for item in _items(value):
        if not isinstance(item, dict):
            continue
        bbox = _numbers(item.get("bbox"), 4)
        if bbox is not None:
            out.append(Box(str(item.get("name") or ""), *bbox))
    return out


def frame_points(value: Any) -> list[Point]:
    """The named world positions of one frame, from a list of {name, xyz} or its JSON string."""
    out = []
    for item in _items(value):
        if not isinstance(item, dict):
            continue
        xyz = _numbers(item.get("xyz"), 3)
        if xyz is not None:
            out.append(Point(str(item.get("name") or ""), xyz))  # type: ignore[arg-type]
    return out
