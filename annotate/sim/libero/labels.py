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


def projected_boxes(model_aabb: np.ndarray, geom_xpos: np.ndarray, geom_xmat: np.ndarray, geoms: GeomSet,
                    camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of each object's visual geom boxes projected into the image (no render, no occlusion).

    `model_aabb` is MuJoCo's geom_aabb (center and half size in the geom's frame). An object is
    visible when its projected box meets the image and it is in front of the camera.
    """
    g = geoms.geoms
    rot = geom_xmat[g].reshape(-1, 3, 3)
    centers = geom_xpos[g] + np.einsum("nij,nj->ni", rot, model_aabb[g, :3])
    corners = box_corners(centers, rot, model_aabb[g, 3:])
    coords, front = camera.project(corners)
    lo = coords.min(axis=1)
    hi = coords.max(axis=1)
    all_front = front.all(axis=1).astype(np.int8)
    x1, y1 = geoms.reduce_min(lo[:, 0]), geoms.reduce_min(lo[:, 1])
    x2, y2 = geoms.reduce_max(hi[:, 0]), geoms.reduce_max(hi[:, 1])
    in_front = np.minimum.reduceat(all_front, geoms.starts).astype(bool) & ~geoms.empty
    size = camera.size
    visible = in_front & (x2 >= 0) & (y2 >= 0) & (x1 < size) & (y1 < size)
    box = np.stack([x1, y1, x2, y2], axis=1)
    box = np.where(np.isfinite(box), box, 0)
    return np.clip(np.floor(box), 0, size - 1).astype(np.int32), visible


def distances(point: np.ndarray, model_aabb: np.ndarray, geom_xpos: np.ndarray, geom_xmat: np.ndarray,
              geoms: GeomSet) -> np.ndarray:
    """Distance (m) from a point to each owner's nearest geom box (0 inside one)."""
    g = geoms.geoms
    rot = geom_xmat[g].reshape(-1, 3, 3)
    local = np.einsum("nji,nj->ni", rot, point[None, :] - geom_xpos[g]) - model_aabb[g, :3]
    outside = np.maximum(np.abs(local) - model_aabb[g, 3:], 0.0)
    return geoms.reduce_min(np.linalg.norm(outside, axis=1))
