"""Stored states -> per-step geometric labels: boxes, gripper pixel, distances, nearest object.

For every step the stored flattened state is set (exact, no physics), then one segmentation
frame is rendered and reduced to each object's box, or (the faster option) each object's geom
boxes are projected without rendering. Everything is in the raw image frame of the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from annotate.progress import report

from annotate.sim.libero.camera import Camera
from annotate.sim.libero.labels import GeomSet, OwnerPoints, distances, mask_boxes, projected_boxes
from annotate.sim.libero.render import Renderer
from annotate.rotations import rotation_vector
from annotate.sim.libero.scene import AGENTVIEW, LiberoScene


class BoxMode(str, Enum):
    segmentation = "segmentation"  # visible boxes from a segmentation render (tight, occlusion-aware)
    projection = "projection"  # projected mesh vertices (no render: faster, ignores occlusion)


@dataclass(frozen=True)
class ReplayLabels:
    """Labels of T steps for the K objects of a scene (raw frame pixels)."""

    names: tuple[str, ...]
    boxes: np.ndarray  # (T, K, 4) int32 [x1, y1, x2, y2]
    visible: np.ndarray  # (T, K) bool
    gripper_px: np.ndarray  # (T, 2) float64 continuous (col, row)
    ee_pos: np.ndarray  # (T, 3)
    ee_ori: np.ndarray  # (T, 3) axis-angle of the grip site
    gripper_qpos: np.ndarray  # (T, 2)
    object_pos: np.ndarray  # (T, K, 3)
    distances: np.ndarray  # (T, K) gripper to each object's nearest geom box, metres
    part_names: tuple[str, ...]
    part_distances: np.ndarray  # (T, P) gripper to each body of each object

    @property
    def nearest(self) -> np.ndarray:
        return np.argmin(self.distances, axis=1)


class Replayer:
    """Replays episodes of one scene at one image size (reused across that task's episodes)."""

    def __init__(self, scene: LiberoScene, size: int, mode: BoxMode = BoxMode.segmentation, min_pixels: int = 1,
                 camera: str = AGENTVIEW) -> None:
        self.scene = scene
        self.size = size
        self.mode = BoxMode(mode)
        self.min_pixels = min_pixels
        self.renderer = Renderer(scene, camera, size) if self.mode is BoxMode.segmentation else None
        self.camera_id = scene.sim.model.camera_name2id(camera)
        objects = scene.objects
        self.objects = objects
        self.object_geoms = GeomSet.of(objects.visual_geoms)
        self.part_names = tuple(objects.parts)
        self.part_geoms = GeomSet.of([objects.parts[p] for p in self.part_names])
        self.aabb = np.array(scene.model.geom_aabb).reshape(-1, 6)
        self.points = OwnerPoints.of(scene.model, objects.visual_geoms) if self.mode is BoxMode.projection else None

    def camera(self) -> Camera:
        return Camera.from_sim(self.scene.model, self.scene.data, self.camera_id, self.size)

    def step_labels(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Boxes and visibility of the objects in the scene's current state."""
        data = self.scene.data
        if self.renderer is not None:
            return mask_boxes(self.renderer.geom_ids(), self.objects, self.min_pixels)
        assert self.points is not None
        return projected_boxes(self.points, np.asarray(data.geom_xpos), np.asarray(data.geom_xmat), camera)

    def end_effectors(self, states: np.ndarray) -> np.ndarray:
        """(T, 3) grip-site positions of stored states (state set only, no render)."""
        out = np.zeros((states.shape[0], 3))
        for i in range(states.shape[0]):
            self.scene.set_state(states[i])
            out[i] = self.scene.ee_pos()
        return out

    def replay(self, states: np.ndarray) -> ReplayLabels:
        scene = self.scene
        t, k = states.shape[0], len(self.objects.names)
        boxes = np.zeros((t, k, 4), dtype=np.int32)
        visible = np.zeros((t, k), dtype=bool)
        ee = np.zeros((t, 3))
        ori = np.zeros((t, 3))
        qpos = np.zeros((t, 2))
        obj = np.zeros((t, k, 3))
        dist = np.zeros((t, k))
        pdist = np.zeros((t, len(self.part_names)))
        camera = None
        data = scene.data
        for i in range(t):
            report(i, t)
            scene.set_state(states[i])
            if camera is None:
                camera = self.camera()
            boxes[i], visible[i] = self.step_labels(camera)
            ee[i] = scene.ee_pos()
            ori[i] = rotation_vector(data.site_xmat[scene.grip_site])
            qpos[i] = scene.gripper_qpos()
            obj[i] = scene.object_positions()
            xpos, xmat = np.asarray(data.geom_xpos), np.asarray(data.geom_xmat)
            dist[i] = distances(ee[i], self.aabb, xpos, xmat, self.object_geoms)
            pdist[i] = distances(ee[i], self.aabb, xpos, xmat, self.part_geoms)
        report(t, t)
        pixels = camera.project(ee)[0] if camera is not None else np.zeros((0, 2))
        return ReplayLabels(self.objects.names, boxes, visible, pixels, ee, ori, qpos, obj, dist, self.part_names, pdist)
