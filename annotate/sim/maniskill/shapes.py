"""The objects of the scenes: primitive shapes in named colours, and how SAPIEN builds them.

ClevrSkills' HyT tasks use primitive shapes; here a cube, an upright cylinder and a hexagonal
prism, each a few centimetres across so that the 16 mm suction stick can hold it by its top face
and four of them stack into a tower the Panda can still reach over. Geometry that the oracle and
the success checks need (half height, the footprint radius for clearances, the radius of the flat
top the suction cup may touch, the corner points for image boxes) lives with the shape, so every
caller agrees on it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

# Distinct, nameable colours (RGB 0-1); names are what prompts and thoughts say ("red cube").
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.10, 0.10),
    "green": (0.10, 0.62, 0.20),
    "blue": (0.12, 0.25, 0.80),
    "yellow": (0.92, 0.80, 0.10),
    "purple": (0.50, 0.20, 0.65),
    "orange": (0.95, 0.48, 0.08),
    "cyan": (0.10, 0.72, 0.78),
    "pink": (0.93, 0.45, 0.65),
}


@dataclass(frozen=True)
class Shape:
    """A primitive resting on its flat bottom, centred on its own origin."""

    name: str
    half_height: float
    radius: float  # circumscribed radius of the footprint: clearance between objects
    top_radius: float  # inscribed radius of the flat top: where a suction cup holds
    sides: int  # 4 = square, 6 = hexagon, 0 = circle

    @cached_property
    def corners(self) -> np.ndarray:
        """Points on the outline of the solid (object frame), for projected image boxes."""
        if self.sides == 0:
            ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        else:
            ang = np.arange(self.sides) * 2 * np.pi / self.sides + (np.pi / 4 if self.sides == 4 else 0.0)
        ring = np.stack([np.cos(ang) * self.radius, np.sin(ang) * self.radius], axis=1)
        top = np.column_stack([ring, np.full(len(ring), self.half_height)])
        bottom = np.column_stack([ring, np.full(len(ring), -self.half_height)])
        return np.vstack([top, bottom])


CUBE = Shape("cube", half_height=0.02, radius=0.02 * np.sqrt(2), top_radius=0.02, sides=4)
CYLINDER = Shape("cylinder", half_height=0.02, radius=0.021, top_radius=0.021, sides=0)
HEXAGON = Shape("hexagon", half_height=0.016, radius=0.024, top_radius=0.024 * np.cos(np.pi / 6), sides=6)
SHAPES: dict[str, Shape] = {s.name: s for s in (CUBE, CYLINDER, HEXAGON)}


def hexagon_mesh(shape: Shape = HEXAGON) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, triangles and per-vertex normals of a flat-shaded hexagonal prism."""
    ang = np.arange(6) * np.pi / 3
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) * shape.radius
    h = shape.half_height
    verts: list[list[float]] = []
    normals: list[list[float]] = []
    tris: list[list[int]] = []

    def face(points: list[np.ndarray], normal: np.ndarray) -> None:
        base = len(verts)
        verts.extend(p.tolist() for p in points)
        normals.extend([normal.tolist()] * len(points))
        tris.extend([base, base + i, base + i + 1] for i in range(1, len(points) - 1))

    face([np.array([x, y, h]) for x, y in ring], np.array([0.0, 0.0, 1.0]))
    face([np.array([x, y, -h]) for x, y in ring[::-1]], np.array([0.0, 0.0, -1.0]))
    for i in range(6):
        a, b = ring[i], ring[(i + 1) % 6]
        mid = (a + b) / 2
        n = np.array([mid[0], mid[1], 0.0]) / np.linalg.norm(mid)
        face([np.array([*a, -h]), np.array([*b, -h]), np.array([*b, h]), np.array([*a, h])], n)
    return np.array(verts), np.array(tris, dtype=np.uint32), np.array(normals)


def hexagon_obj_file(folder: Path, shape: Shape = HEXAGON) -> Path:
    """The prism as a Wavefront .obj (SAPIEN loads convex collision and visual meshes from files).

    Written once per shape size into the cache, under a name that encodes the size; the content
    is a pure function of the shape, so concurrent workers writing it race harmlessly.
    """
    path = folder / f"hexagon_r{shape.radius:.4f}_h{shape.half_height:.4f}.obj"
    if path.exists():
        return path
    verts, tris, normals = hexagon_mesh(shape)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in tris]
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path
