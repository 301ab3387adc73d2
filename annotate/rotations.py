"""Every rotation conversion of the toolkit (numpy only; mujoco imported lazily by quaternion_xyzw).

Conventions are in each name or docstring: LIBERO axis-angle (rotation_vector), robosuite xyzw
quaternions (quaternion_xyzw), teleop roll/pitch/yaw = extrinsic x-y-z Euler angles with xyzw
quaternions (quat_to_rpy, rpy_to_quat), ManiSkill / SAPIEN wxyz quaternions (quat_to_matrix,
rotvec_between, quat_multiply).
"""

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


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion [w, x, y, z]."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotvec_between(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Axis-angle vector r, in q_from's own frame, with q_to = q_from * exp(r)."""
    w0, v0 = q_from[0], -np.asarray(q_from[1:])  # conjugate of q_from
    w1, v1 = q_to[0], np.asarray(q_to[1:])
    w = w0 * w1 - v0 @ v1
    v = w0 * v1 + w1 * v0 + np.cross(v0, v1)
    if w < 0:  # the short way round
        w, v = -w, -v
    s = np.linalg.norm(v)
    if s < 1e-12:
        return np.zeros(3)
    return v / s * 2 * np.arctan2(s, w)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w0, x0, y0, z0 = a
    w1, x1, y1, z1 = b
    return np.array([
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ])
