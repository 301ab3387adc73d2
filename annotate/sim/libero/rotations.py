"""Rotation conversions for end-effector orientations (no scipy / robosuite needed)."""

from __future__ import annotations

import numpy as np


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis * angle of a 3x3 rotation matrix, LIBERO's obs/ee_ori convention (angle in [0, pi])."""
    rot = np.asarray(rot, dtype=np.float64).reshape(3, 3)
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    skew = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-8:
        return skew / 2.0
    if np.pi - angle < 1e-4:  # near pi the skew part vanishes: the axis is the dominant column of R + I
        m = (rot + np.eye(3)) / 2.0
        axis = m[:, int(np.argmax(np.diag(m)))]
        return axis / np.linalg.norm(axis) * angle
    return skew * (angle / (2.0 * np.sin(angle)))


def quaternion_xyzw(rot: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternion of a rotation matrix (robosuite's eef quaternion order)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(rot, dtype=np.float64).reshape(-1))
    return np.array([q[1], q[2], q[3], q[0]])
