"""Local geometric verification of a candidate object (seed 004 section III-B).

"Robust and Efficient Object Change Detection by Combining Global Semantic Information and
Local Geometric Verification" (Langer et al.), section III-B and Fig. 4: a candidate that
global differencing found may be a permanent object that moved a little, or geometry
warped by noise and localisation error. For each candidate:

1. crop the other cloud around it (reference crop margin 0.2 m) and its own cloud around
   it (current crop margin 0.05 m);
2. plane-plane alignment: the supporting plane under the object in the current crop is
   aligned to the nearest horizontal plane of the reference crop with the rotations about
   x and y fixed. Between two horizontal planes only the vertical offset is observable
   (x, y and yaw slide freely along a plane), so this step is an ICP on z alone, with
   correspondences within 0.05 m (Table II "ICP max. dist. plane");
3. the plane points are removed, and the object is aligned to the reference crop by an
   ICP restricted to x, y and yaw (correspondences within 0.15 m, Table II "ICP max. dist.
   object"): nearest neighbours, then the 2D Procrustes (Kabsch) solution on x, y;
4. overlap = the share of aligned object points with a reference point within 0.014 m
   (eq. 1 with Table II "max. diff. dist."). Above 0.7 (Table II "min. rejection
   overlap") the candidate is a permanent object that moved slightly: not a change.

"Reference" here means the cloud the candidate is checked against: the reference map for
a new candidate, the session for a missing one. Map frame, metres, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.geometry.clustering import Cluster

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class VerificationParams:
    """Local verification parameters, defaults from seed 004 Table II (LV rows).

    - ``reference_margin`` 0.2 m: "reference crop margin"; permanent objects may move
      within it (section III-B: "a dimension of 20 cm");
    - ``current_margin`` 0.05 m: "current crop margin", the supporting plane around it;
    - ``plane_max_distance`` 0.05 m: "ICP max. dist. plane";
    - ``object_max_distance`` 0.15 m: "ICP max. dist. object";
    - ``overlap_distance`` 0.014 m: "max. diff. dist.", eq. 1's d for the overlap;
    - ``min_overlap`` 0.7: "min. rejection overlap";
    - ``plane_distance`` 0.01 m: Table II RANSAC distance threshold, the plane's thickness;
    - ``icp_iterations``, ``icp_tolerance``: ours (stop when a step moves < 0.1 mm).
    """

    reference_margin: float = 0.2
    current_margin: float = 0.05
    plane_max_distance: float = 0.05
    object_max_distance: float = 0.15
    overlap_distance: float = 0.014
    min_overlap: float = 0.7
    plane_distance: float = 0.01
    icp_iterations: int = 30
    icp_tolerance: float = 1e-4


@dataclass(frozen=True)
class Verification:
    """The outcome for one candidate: the alignment found and the overlap after it.

    ``dx, dy, dz`` metres and ``dyaw`` radians (about the object's centre) move the object
    onto the reference; ``static`` is overlap > ``min_overlap``.
    """

    overlap: float
    static: bool
    dx: float = 0.0
    dy: float = 0.0
    dz: float = 0.0
    dyaw: float = 0.0
    reference_points: int = 0


def crop(points: NDArray[np.floating], lo: FloatArray, hi: FloatArray) -> FloatArray:
    """The points of ``points`` inside the axis-aligned box [lo, hi]."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts[np.all((pts >= lo) & (pts <= hi), axis=1)]


def plane_offset(
    current: FloatArray, reference: FloatArray, height: float, params: VerificationParams
) -> tuple[float, float] | None:
    """(dz, reference plane height) aligning the plane at ``height`` to the reference's.

    z-only ICP: the current plane points (within ``plane_distance`` of ``height``) are
    matched to reference points within ``plane_max_distance``, and moved by the mean
    vertical residual, until it settles. ``None`` when either crop shows no plane there.
    """
    plane = current[np.abs(current[:, 2] - height) < params.plane_distance]
    near = reference[np.abs(reference[:, 2] - height) < params.plane_max_distance]
    if len(plane) < 3 or len(near) < 3:
        return None
    tree = cKDTree(near)
    dz = 0.0
    for _ in range(params.icp_iterations):
        moved = plane + np.array([0.0, 0.0, dz])
        dist, idx = tree.query(moved, distance_upper_bound=params.plane_max_distance)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            return None
        step = float(np.median(near[idx[ok], 2] - moved[ok, 2]))
        dz += step
        if abs(step) < params.icp_tolerance:
            break
    return dz, height + dz


def icp_xy_yaw(
    source: FloatArray, target: FloatArray, max_distance: float, params: VerificationParams
) -> tuple[FloatArray, float, float, float]:
    """ICP of ``source`` onto ``target`` restricted to x, y and yaw about z.

    Each iteration pairs every source point with its nearest target point (within
    ``max_distance``) and solves the 2D Procrustes problem on x, y in closed form:
    θ = atan2(Σ p'×q', Σ p'·q') on the centred pairs, t = q̄ − R(θ) p̄. Returns the moved
    source and the total (dx, dy, dyaw), the rotation being about the source's centroid.
    """
    tree = cKDTree(target)
    moved = source.copy()
    yaw = 0.0
    for _ in range(params.icp_iterations):
        dist, idx = tree.query(moved, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        p, q = moved[ok, :2], target[idx[ok], :2]
        p_mean, q_mean = p.mean(axis=0), q.mean(axis=0)
        pc, qc = p - p_mean, q - q_mean
        theta = float(
            np.arctan2(
                np.sum(pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0]),
                np.sum(pc[:, 0] * qc[:, 0] + pc[:, 1] * qc[:, 1]),
            )
        )
        c, s = np.cos(theta), np.sin(theta)
        rot = np.array([[c, -s], [s, c]])
        before = moved[:, :2].copy()
        moved[:, :2] = (moved[:, :2] - p_mean) @ rot.T + q_mean
        yaw += theta
        if np.abs(moved[:, :2] - before).max() < params.icp_tolerance:
            break
    shift = moved[:, :2].mean(axis=0) - source[:, :2].mean(axis=0)
    return moved, float(shift[0]), float(shift[1]), yaw


def verify(
    cluster: Cluster,
    current: NDArray[np.floating],
    reference: NDArray[np.floating],
    params: VerificationParams = VerificationParams(),
) -> Verification:
    """Local verification of ``cluster`` (from cloud ``current``) against ``reference``."""
    obj = np.asarray(cluster.points, dtype=np.float64)
    lo, hi = obj.min(axis=0), obj.max(axis=0)
    ref_crop = crop(reference, lo - params.reference_margin, hi + params.reference_margin)
    if len(ref_crop) < 3:
        return Verification(overlap=0.0, static=False, reference_points=len(ref_crop))
    dz = 0.0
    if cluster.support_height is not None:
        cur_crop = crop(current, lo - params.current_margin, hi + params.current_margin)
        aligned = plane_offset(cur_crop, ref_crop, cluster.support_height, params)
        if aligned is not None:
            dz, ref_height = aligned
            obj = obj[obj[:, 2] - cluster.support_height > params.plane_distance]
            ref_crop = ref_crop[ref_crop[:, 2] - ref_height > params.plane_distance]
    if len(obj) == 0 or len(ref_crop) < 3:
        return Verification(overlap=0.0, static=False, dz=dz, reference_points=len(ref_crop))
    obj = obj + np.array([0.0, 0.0, dz])
    moved, dx, dy, dyaw = icp_xy_yaw(obj, ref_crop, params.object_max_distance, params)
    dist, _ = cKDTree(ref_crop).query(moved, distance_upper_bound=params.overlap_distance)
    overlap = float(np.mean(dist < params.overlap_distance))
    return Verification(
        overlap=overlap,
        static=overlap > params.min_overlap,
        dx=dx,
        dy=dy,
        dz=dz,
        dyaw=dyaw,
        reference_points=len(ref_crop),
    )
