"""Small vectorised geometry helpers shared by the simulator modules.

Conventions follow the wire contract: map frame z up, camera optical frame (x right,
y down, z forward), quaternions in [qx, qy, qz, qw] order.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]
BoolArray = NDArray[np.bool_]


def wrap_angle(angle: FloatArray | float) -> FloatArray | float:
    """Wrap angles to [-pi, pi) so yaws stay comparable."""
    return (np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi


def rot_z(yaw: float) -> FloatArray:
    """3x3 rotation about the map z axis."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_rotation(heading: float, pitch: float) -> FloatArray:
    """R_map_camera of an optical camera looking along `heading`, tilted down by `pitch`.

    Columns are the camera axes in the map frame: x right, y down, z forward.
    """
    cp, sp = math.cos(pitch), math.sin(pitch)
    ch, sh = math.cos(heading), math.sin(heading)
    forward = np.array([cp * ch, cp * sh, -sp])
    right = np.array([sh, -ch, 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def quat_from_matrix(rot: FloatArray) -> FloatArray:
    """Unit quaternion [qx, qy, qz, qw] of a rotation matrix (Shepperd's method), qw >= 0."""
    m = rot
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = math.sqrt(trace + 1.0) * 2.0
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def matrix_from_quat(quat: FloatArray) -> FloatArray:
    """Rotation matrix of a quaternion [qx, qy, qz, qw] (normalised first)."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def segments_blocked(
    starts: FloatArray,
    ends: FloatArray,
    box_centers: FloatArray,
    box_half: FloatArray,
    box_yaw: FloatArray,
    eps: float = 1e-3,
) -> BoolArray:
    """Whether each segment start->end crosses each yawed box (slab test).

    `starts`, `ends`: (S, 3); boxes: (B, 3), (B, 3), (B,). Returns a (S, B) bool array.
    The last `eps` of each segment is ignored so that a point on a surface is not blocked
    by the surface it rests on.
    """
    n_seg, n_box = starts.shape[0], box_centers.shape[0]
    if n_seg == 0 or n_box == 0:
        return np.zeros((n_seg, n_box), dtype=bool)
    c, s = np.cos(box_yaw), np.sin(box_yaw)

    def to_local(points: FloatArray) -> FloatArray:
        """Points (S, 3) in every box frame: (S, B, 3)."""
        d = points[:, None, :] - box_centers[None, :, :]
        lx = c * d[..., 0] + s * d[..., 1]
        ly = -s * d[..., 0] + c * d[..., 1]
        return np.stack([lx, ly, d[..., 2]], axis=-1)

    p0 = to_local(starts)
    direction = to_local(ends) - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        t1 = (-box_half[None] - p0) * inv
        t2 = (box_half[None] - p0) * inv
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    parallel = np.abs(direction) < 1e-12
    inside = np.abs(p0) <= box_half[None]
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), t_near)
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), t_far)
    enter = t_near.max(axis=-1)
    leave = t_far.min(axis=-1)
    length = np.linalg.norm(ends - starts, axis=1)
    t_max = np.clip(1.0 - eps / np.maximum(length, 1e-9), 0.0, 1.0)[:, None]
    hit: BoolArray = (enter <= leave) & (leave >= 0.0) & (enter <= t_max)
    return hit


def project_points(
    points_cam: FloatArray, fx: float, fy: float, cx: float, cy: float
) -> tuple[FloatArray, FloatArray]:
    """Pinhole projection of camera-frame points (..., 3) to pixel coordinates (u, v)."""
    z = points_cam[..., 2]
    u = fx * points_cam[..., 0] / z + cx
    v = fy * points_cam[..., 1] / z + cy
    return u, v
