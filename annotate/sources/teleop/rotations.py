"""Orientation conventions of teleop recordings, reduced to one: roll / pitch / yaw in radians.

Roll, pitch and yaw are the extrinsic x-y-z Euler angles of the end effector in the robot base
frame, R = Rz(yaw) @ Ry(pitch) @ Rx(roll), the convention xArm, UR and most teleop stacks log.
Quaternions (either component order) are converted to it, so every source yields the same
[x, y, z, roll, pitch, yaw] pose and the action's dphi means the same thing everywhere.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles mapped to [-pi, pi): a yaw going from 179 deg to -179 deg is a +2 deg step."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def quat_to_rpy(quat_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions [x, y, z, w] -> (N, 3) roll, pitch, yaw in radians.

    Quaternions are normalised first; a zero quaternion raises ValueError (the caller names the
    file and row).
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm < 1e-9):
        row = int(np.argmax(norm < 1e-9))
        raise ValueError(f"zero-length quaternion at row {row}")
    x, y, z, w = (q / norm[:, None]).T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw -> (N, 4) quaternions [x, y, z, w] (the generator writes these)."""
    r, p, y = (np.asarray(rpy, dtype=np.float64) / 2.0).T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=1)
