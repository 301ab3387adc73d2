"""Per-step geometric labels of a scene: object boxes (segmentation or projection), distances.

Boxes are [x1, y1, x2, y2] inclusive pixel indices in the RAW frame (x = column, y = raw row);
`annotate.sources.libero.orientation` turns them into the dataset's orientation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.sim.libero.camera import Camera, box_corners
from annotate.sim.libero.scene import SceneObjects


@dataclass(frozen=True)
class GeomSet:
    """A flat list of geoms grouped by owner, for vectorised per-owner reductions."""

    geoms: np.ndarray  # (G,) geom ids, owners' geoms concatenated
    starts: np.ndarray  # (K,) where each owner's geoms start in `geoms`
    empty: np.ndarray  # (K,) owners without any geom

    @classmethod
    def of(cls, groups: list[np.ndarray] | tuple[np.ndarray, ...]) -> "GeomSet":
        sizes = np.array([len(g) for g in groups], dtype=np.int64)
        geoms = np.concatenate([np.asarray(g, dtype=np.int64) for g in groups]) if groups else np.zeros(0, np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        return cls(geoms, np.minimum(starts, max(len(geoms) - 1, 0)), sizes == 0)

    def reduce_min(self, values: np.ndarray) -> np.ndarray:
        out = np.minimum.reduceat(values, self.starts) if len(self.geoms) else np.zeros(len(self.starts))
        return np.where(self.empty, np.inf, out)

    def reduce_max(self, values: np.ndarray) -> np.ndarray:
        out = np.maximum.reduceat(values, self.starts) if len(self.geoms) else np.zeros(len(self.starts))
        return np.where(self.empty, -np.inf, out)


def mask_boxes(geom_ids: np.ndarray, objects: SceneObjects, min_pixels: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Tight boxes of what is visible of each object in a geom-id image.

    Returns (K, 4) int32 boxes and a (K,) bool visibility (at least `min_pixels` pixels).
    """
    k = len(objects.names)
    lookup = np.concatenate([[0], objects.geom_label])  # geom id -1 (background) -> label 0
    labels = lookup[geom_ids + 1]
    counts = np.bincount(labels.ravel(), minlength=k + 1)[1:]
    boxes = np.zeros((k, 4), dtype=np.int32)
    visible = counts >= max(min_pixels, 1)
    for i in np.flatnonzero(visible):
        mask = labels == i + 1
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        boxes[i] = (cols[0], rows[0], cols[-1], rows[-1])
    return boxes, visible


@dataclass(frozen=True)
class OwnerPoints:
    """Points fixed in each geom's frame (mesh vertices, or a primitive's box corners), grouped
    by owner: projecting them gives the extent of what each owner is made of."""

    local: np.ndarray  # (N, 3) in the frame of geom[i]
    geom: np.ndarray  # (N,) geom of each point
    starts: np.ndarray  # (K,) first point of each owner (points are sorted by owner)
    empty: np.ndarray  # (K,)

    @classmethod
    def of(cls, model: object, groups: list[np.ndarray] | tuple[np.ndarray, ...], max_per_geom: int = 400) -> "OwnerPoints":
        mesh_type = 7  # mjGEOM_MESH
        types, dataid = np.asarray(model.geom_type), np.asarray(model.geom_dataid)  # type: ignore[attr-defined]
        verts, adr, num = np.asarray(model.mesh_vert), np.asarray(model.mesh_vertadr), np.asarray(model.mesh_vertnum)  # type: ignore[attr-defined]
        aabb = np.asarray(model.geom_aabb).reshape(-1, 6)  # type: ignore[attr-defined]
        local, geom, sizes = [], [], []
        for owned in groups:
            count = 0
            for g in owned:
                if types[g] == mesh_type and dataid[g] >= 0:
                    v = verts[adr[dataid[g]]: adr[dataid[g]] + num[dataid[g]]]
                    step = max(1, len(v) // max_per_geom)
                    pts = v[::step]
                else:
                    pts = box_corners(aabb[g, None, :3], np.eye(3)[None], aabb[g, None, 3:])[0]
                local.append(pts)
                geom.append(np.full(len(pts), g, dtype=np.int64))
                count += len(pts)
            sizes.append(count)
        sizes_a = np.array(sizes, dtype=np.int64)
        local_a = np.concatenate(local) if local else np.zeros((0, 3))
        geom_a = np.concatenate(geom) if geom else np.zeros(0, np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes_a)[:-1]]).astype(np.int64)
        return cls(local_a, geom_a, np.minimum(starts, max(len(local_a) - 1, 0)), sizes_a == 0)


def projected_boxes(points: OwnerPoints, geom_xpos: np.ndarray, geom_xmat: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of each object's projected geometry (mesh vertices; no render, no occlusion).

    An object is visible when its projected box meets the image and it is in front of the camera.
    """
    rot = geom_xmat[points.geom].reshape(-1, 3, 3)
    world = geom_xpos[points.geom] + np.einsum("nij,nj->ni", rot, points.local)
    coords, front = camera.project(world)
    x1 = np.minimum.reduceat(coords[:, 0], points.starts)
    y1 = np.minimum.reduceat(coords[:, 1], points.starts)
    x2 = np.maximum.reduceat(coords[:, 0], points.starts)
    y2 = np.maximum.reduceat(coords[:, 1], points.starts)
    in_front = np.minimum.reduceat(front.astype(np.int8), points.starts).astype(bool) & ~points.empty
    size = camera.size
    visible = in_front & (x2 >= 0) & (y2 >= 0) & (x1 < size) & (y1 < size)
    # Pixels whose centres fall inside the projected extent, as the rasteriser fills them.
    box = np.stack([np.ceil(x1 - 0.5), np.ceil(y1 - 0.5), np.floor(x2 - 0.5), np.floor(y2 - 0.5)], axis=1)
    box = np.where(np.isfinite(box), box, 0)
    box[:, 2:] = np.maximum(box[:, 2:], box[:, :2])
    return np.clip(box, 0, size - 1).astype(np.int32), visible


def distances(point: np.ndarray, model_aabb: np.ndarray, geom_xpos: np.ndarray, geom_xmat: np.ndarray,
              geoms: GeomSet) -> np.ndarray:
    """Distance (m) from a point to each owner's nearest geom box (0 inside one)."""
    g = geoms.geoms
    rot = geom_xmat[g].reshape(-1, 3, 3)
    local = np.einsum("nji,nj->ni", rot, point[None, :] - geom_xpos[g]) - model_aabb[g, :3]
    outside = np.maximum(np.abs(local) - model_aabb[g, 3:], 0.0)
    return geoms.reduce_min(np.linalg.norm(outside, axis=1))
