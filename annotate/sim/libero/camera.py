"""Pinhole projection of world points into a MuJoCo camera's stored image.

Pixel coordinates here are in the RAW frame, the one MuJoCo's glReadPixels returns and LIBERO's
HDF5 files store: row 0 is the bottom of the true view (images look upside down), columns run
left to right. `annotate.sources.libero.orientation` maps raw coordinates to the orientation
the dataset is written in. Working in the raw frame keeps the projection, the segmentation
render and the stored images on one pixel grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A fixed camera: world -> camera rotation and position, focal length in pixels, image size."""

    rotation: np.ndarray  # (3, 3) columns = camera x (right), y (up), z (backward) in world
    position: np.ndarray  # (3,)
    focal: float
    size: int

    @classmethod
    def from_sim(cls, model: Any, data: Any, camera_id: int, size: int) -> "Camera":
        fovy = float(model.cam_fovy[camera_id])
        focal = 0.5 * size / np.tan(np.deg2rad(fovy) / 2.0)
        return cls(np.array(data.cam_xmat[camera_id]).reshape(3, 3), np.array(data.cam_xpos[camera_id]), focal, size)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous raw-frame coordinates (col, row) of world points (..., 3), and whether each
        point lies in front of the camera. Pixel (c, r) covers [c, c+1) x [r, r+1)."""
        p = (np.asarray(points, dtype=np.float64) - self.position) @ self.rotation
        depth = -p[..., 2]
        front = depth > 1e-6
        safe = np.where(front, depth, 1.0)
        col = self.focal * p[..., 0] / safe + self.size / 2.0
        row = self.focal * p[..., 1] / safe + self.size / 2.0  # up from the bottom row = raw row
        return np.stack([col, row], axis=-1), front


def pixel_index(coords: np.ndarray, size: int) -> np.ndarray:
    """Integer pixel indices of continuous coordinates, clipped into the image."""
    return np.clip(np.floor(coords), 0, size - 1).astype(np.int32)


def box_corners(centers: np.ndarray, rotations: np.ndarray, half_sizes: np.ndarray) -> np.ndarray:
    """(N, 8, 3) world corners of N oriented boxes (center (N,3), rotation (N,3,3), half size (N,3))."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    local = signs[None, :, :] * half_sizes[:, None, :]
    return centers[:, None, :] + np.einsum("nij,nkj->nki", rotations, local)
