"""Rigid transforms and pinhole projection.

Frames are named in the pytransform3d style: ``camera2map`` maps points from the camera
(optical: x right, y down, z forward) to the map frame (REP 103: z up).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

QUATERNION_TOLERANCE = 1e-3


class GeometryError(ValueError):
    """A transform or quaternion that cannot be used."""


def quaternion_norm_error(quaternion_xyzw: FloatArray) -> FloatArray:
    """|‖q‖ − 1| for one quaternion (4,) or many (N, 4)."""
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    return np.asarray(np.abs(np.linalg.norm(q, axis=-1) - 1.0), dtype=np.float64)


def rotations_from_quaternions(quaternion_xyzw: FloatArray) -> FloatArray:
    """Rotation matrices (N, 3, 3) from quaternions (N, 4) in ROS/TUM order x, y, z, w.

    The quaternions are normalised first; callers reject those off by more than
    ``QUATERNION_TOLERANCE`` before they get here.
    """
    q = np.atleast_2d(np.asarray(quaternion_xyzw, dtype=np.float64))
    if q.shape[-1] != 4:
        raise GeometryError(f"expected quaternions of shape (N, 4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quaternions_from_rotations(rotations: FloatArray) -> FloatArray:
    """Quaternions (N, 4) x, y, z, w with w >= 0 from rotation matrices (N, 3, 3)."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((r.shape[0], 4))
    for i, m in enumerate(r):
        trace = m[0, 0] + m[1, 1] + m[2, 2]
        if trace > 0:
            s = 2.0 * np.sqrt(trace + 1.0)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        else:
            k = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
            a, b = (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[k, k] - m[a, a] - m[b, b])
            v = np.empty(4)
            v[k] = 0.25 * s
            v[a] = (m[a, k] + m[k, a]) / s
            v[b] = (m[b, k] + m[k, b]) / s
            v[3] = (m[b, a] - m[a, b]) / s
            out[i] = v
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    return out


def yaw_rotations(yaw: FloatArray) -> FloatArray:
    """Rotations (N, 3, 3) about the map z axis by ``yaw`` (N,) radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros((np.size(yaw), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def points_in_boxes(
    points: FloatArray, centers: FloatArray, sizes: FloatArray, yaws: FloatArray
) -> NDArray[np.bool_]:
    """Whether point i lies inside oriented box i, all arrays row-aligned (N, 3) / (N,)."""
    d = np.asarray(points) - np.asarray(centers)
    c, s = np.cos(yaws), np.sin(yaws)
    local_x = c * d[:, 0] + s * d[:, 1]
    local_y = -s * d[:, 0] + c * d[:, 1]
    half = 0.5 * np.asarray(sizes)
    return (
        (np.abs(local_x) <= half[:, 0])
        & (np.abs(local_y) <= half[:, 1])
        & (np.abs(d[:, 2]) <= half[:, 2])
    )


def to_box_frame(vectors: FloatArray, yaw: FloatArray) -> FloatArray:
    """(..., 3) vectors in the frame of boxes turned by ``yaw`` (...,) about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y, vectors[..., 2]], axis=-1)


def ray_box_interval(
    origin: FloatArray, direction: FloatArray, half: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Slab test in boxes' own frames: the ray parameters (...,) at which rays
    ``origin + t · direction`` (..., 3) enter and leave the boxes of half extents ``half``
    (..., 3) centred at 0; t_enter > t_exit where a ray misses its box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - origin) / direction
        t2 = (half - origin) / direction
    parallel = direction == 0.0
    inside_slab = np.abs(origin) <= half
    t_low = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    t_high = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    return t_low.max(axis=-1), t_high.min(axis=-1)


def segments_hit_boxes(
    starts: FloatArray,
    ends: FloatArray,
    centers: FloatArray,
    sizes: FloatArray,
    yaws: FloatArray,
    stop_before: float = 0.95,
) -> NDArray[np.bool_]:
    """Slab test: does segment i (start→end) cross oriented box i before ``stop_before``?

    Row-aligned arrays of shape (N, 3) and (N,). The fraction ``stop_before`` of the
    segment is tested so that a box touching the end point (the target) does not count.
    """
    centers = np.asarray(centers, dtype=np.float64)
    origin = to_box_frame(np.asarray(starts, dtype=np.float64) - centers, yaws)
    direction = to_box_frame(np.asarray(ends, dtype=np.float64) - centers, yaws) - origin
    t_enter, t_exit = ray_box_interval(origin, direction, 0.5 * np.asarray(sizes, np.float64))
    hit: NDArray[np.bool_] = (t_enter <= t_exit) & (t_exit >= 0.0) & (t_enter <= stop_before)
    return hit


def extents_similar(a: FloatArray, b: FloatArray, ratio: float) -> NDArray[np.bool_]:
    """Whether boxes of extents ``a`` and ``b`` (..., 3) have all sorted extents within a
    factor ``ratio`` of each other; broadcasts over the leading axes (row-wise for (K, 3)
    and (K, 3), pairwise for (A, 1, 3) and (1, B, 3))."""
    sa, sb = _sorted_extents(a), _sorted_extents(b)
    close: NDArray[np.bool_] = np.all(np.abs(np.log(sa / sb)) <= np.log(ratio), axis=-1)
    return close


def extents_within(a: FloatArray, b: FloatArray, ratio: float) -> NDArray[np.bool_]:
    """Whether boxes of extents ``a`` are no larger than ``ratio`` times boxes ``b``,
    sorted extent by sorted extent (a piece of an object against the object; broadcasts
    as ``extents_similar``)."""
    within: NDArray[np.bool_] = np.all(_sorted_extents(a) <= ratio * _sorted_extents(b),
                                       axis=-1)
    return within


def _sorted_extents(size: FloatArray) -> FloatArray:
    """Box extents (..., 3) sorted along the last axis, floored at 1 mm."""
    return np.sort(np.maximum(np.asarray(size, dtype=np.float64), 1e-3), axis=-1)


def ball_pairs(
    tree: cKDTree, queries: FloatArray, radius: float | FloatArray
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """All (query i, tree point j) pairs within ``radius`` (scalar or one per query), as two
    flat index arrays: the k-d tree's lists of lists without a Python loop per pair."""
    found = tree.query_ball_point(queries, r=radius)
    lengths = np.fromiter((len(f) for f in found), dtype=np.int64, count=len(found))
    if lengths.sum() == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    i = np.repeat(np.arange(len(found), dtype=np.int64), lengths)
    j = np.concatenate([np.asarray(f, dtype=np.int64) for f in found if f])
    return i, j


def box_corners(center: FloatArray, size: FloatArray, yaw: FloatArray) -> FloatArray:
    """The 8 corners of yawed boxes: (..., 3) centres/sizes, (...) yaws -> (..., 8, 3)."""
    center = np.asarray(center, dtype=float)
    half = np.asarray(size, dtype=float) / 2.0
    local = _CORNER_SIGNS * half[..., None, :]
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.asarray(center[..., None, :] + np.stack([x, y, local[..., 2]], axis=-1),
                      dtype=np.float64)


_CORNER_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
)


def row_iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """Intersection over union of image boxes ``[u_min, v_min, u_max, v_max]``, element
    by element over broadcast leading axes ((..., 4) -> (...)); 0 where the union is
    empty (and for NaN boxes)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    inter = (np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]),
                     0.0, None)
             * np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]),
                       0.0, None))
    area_a = np.clip(a[..., 2] - a[..., 0], 0.0, None) * np.clip(a[..., 3] - a[..., 1], 0.0,
                                                                   None)
    area_b = np.clip(b[..., 2] - b[..., 0], 0.0, None) * np.clip(b[..., 3] - b[..., 1], 0.0,
                                                                   None)
    union = area_a + area_b - inter
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    return np.asarray(iou, dtype=np.float64)


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Intersection over union of every box of ``boxes_a`` (n, 4) with every box of
    ``boxes_b`` (m, 4): (n, m) float64, 0 where both areas are empty."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(1, -1, 4)
    return row_iou(a, b)
