"""A session's reconstruction registered to the site's reference by ICP.

*Object Persistence in 3D for Home Robots* (seed 001, section III-A) registers each visit's
cloud to the previous one before differencing, with point-to-point ICP and no odometry.
Here the patrol's poses already put the session in the map frame, so ICP is seeded with
the identity and only corrects the residual drift; it is point-to-plane (which converges
in a fraction of a second on 100 k points where point-to-point crawls along walls), coarse
then fine, on voxel-downsampled clouds. A result that is not trustworthy (little overlap,
a large residual, an implausibly large correction) is reported with ``ok = False`` and a
reason rather than applied: *Robust and Efficient Object Change Detection by Combining
Global Semantic Information and Local Geometric Verification* (seed 004) notes how
sensitive global differencing is to misalignment, so a wrong correction is worse than
none.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.geometry.open3d_import import open3d
from app.geometry.reconstruction import Reconstruction, cell_centers, cell_keys

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RegistrationParams:
    """ICP settings and acceptance limits.

    ``max_distance`` (m) is the final correspondence distance; a coarse pass first runs
    at ``coarse_factor`` times it (and the voxel) so that drifts of a few centimetres
    are caught. ``voxel`` (m) downsamples both clouds for ICP. The result is accepted
    when at least ``min_fitness`` of the session's points have a reference point within
    ``max_distance``, the inlier RMSE is at most ``max_rmse``, and the correction moves
    by at most ``max_translation`` metres and turns by at most ``max_rotation`` radians
    (a patrol's pose drift is centimetres, not decimetres). Clouds with fewer than
    ``min_points`` points after downsampling are not registered.
    """

    max_distance: float = 0.05
    iterations: int = 30
    voxel: float = 0.03
    coarse_factor: float = 3.0
    min_fitness: float = 0.5
    max_rmse: float = 0.03
    max_translation: float = 0.3
    max_rotation: float = 0.2
    min_points: int = 100


@dataclass(frozen=True)
class Registration:
    """The map correction of a session: ``transform`` (4, 4) maps session points to
    corrected ones (corrected = T @ p); the identity when ``ok`` is False, and then
    ``reason`` says why. ``fitness`` and ``rmse`` are ICP's last estimate (share of
    session points with a reference point within ``max_distance``, and their RMSE)."""

    transform: FloatArray
    fitness: float
    rmse: float
    ok: bool
    reason: str | None


def _refused(reason: str, fitness: float = 0.0, rmse: float = 0.0) -> Registration:
    return Registration(np.eye(4), fitness, rmse, False, reason)


def _cloud(o3d: Any, rec: Reconstruction, voxel: float) -> Any:
    """A legacy open3d cloud of ``rec``'s points and normals, voxel-downsampled; normals
    estimated when the reconstruction has none."""
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.asarray(rec.points, np.float64))
    normals = np.asarray(rec.normals, np.float64)
    if len(normals) == len(rec.points) and np.any(normals):
        cloud.normals = o3d.utility.Vector3dVector(normals)
    cloud = cloud.voxel_down_sample(voxel)
    if not cloud.has_normals() and len(cloud.points) >= 3:
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return cloud


def rotation_angle(transform: FloatArray) -> float:
    """The rotation angle (radians) of a rigid transform (4, 4)."""
    cos = (np.trace(np.asarray(transform)[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def register(session: Reconstruction, reference: Reconstruction,
             params: RegistrationParams = RegistrationParams()) -> Registration:
    """The correction that aligns ``session`` to ``reference`` (point-to-plane ICP seeded
    with the identity). Never raises for poor input: empty, tiny or non-overlapping
    clouds give ``ok = False`` with a reason."""
    o3d = open3d()
    reg = o3d.pipelines.registration
    for name, rec in (("session", session), ("reference", reference)):
        if len(rec) < params.min_points:
            return _refused(f"too few {name} points ({len(rec)} < {params.min_points})")
    transform = np.eye(4)
    estimate = reg.TransformationEstimationPointToPlane()
    result = None
    for factor in (params.coarse_factor, 1.0):
        source = _cloud(o3d, session, params.voxel * factor)
        target = _cloud(o3d, reference, params.voxel * factor)
        if min(len(source.points), len(target.points)) < params.min_points:
            return _refused(f"too few points after downsampling to {params.voxel * factor} m "
                            f"({len(source.points)} session, {len(target.points)} reference)")
        result = reg.registration_icp(
            source, target, params.max_distance * factor, transform, estimate,
            reg.ICPConvergenceCriteria(max_iteration=params.iterations),
        )
        transform = np.asarray(result.transformation, np.float64)
    assert result is not None
    fitness, rmse = float(result.fitness), float(result.inlier_rmse)
    shift, turn = float(np.linalg.norm(transform[:3, 3])), rotation_angle(transform)
    if fitness < params.min_fitness:
        return _refused(f"fitness {fitness:.2f} < {params.min_fitness}", fitness, rmse)
    if rmse > params.max_rmse:
        return _refused(f"rmse {rmse:.3f} m > {params.max_rmse} m", fitness, rmse)
    if shift > params.max_translation:
        return _refused(f"correction of {shift:.2f} m > {params.max_translation} m",
                        fitness, rmse)
    if turn > params.max_rotation:
        return _refused(f"correction of {turn:.2f} rad > {params.max_rotation} rad",
                        fitness, rmse)
    return Registration(transform, fitness, rmse, True, None)


def moved_points(points: NDArray[np.float32], transform: FloatArray) -> NDArray[np.float32]:
    """(N, 3) points moved by ``transform`` (4, 4), computed in float64, kept float32."""
    t = np.asarray(transform, np.float64)
    moved: NDArray[np.float32] = (np.asarray(points, np.float64) @ t[:3, :3].T
                                  + t[:3, 3]).astype(np.float32)
    return moved


def transformed(rec: Reconstruction, transform: FloatArray) -> Reconstruction:
    """``rec`` moved by ``transform`` (4, 4): points and normals exactly; the observed and
    occupied cells approximately, by moving each cell's centre and keying the cell it
    lands in (a rotation can merge two cells into one and leave a neighbour unmarked —
    a few per cent of cells at the rotations registration accepts)."""
    t = np.asarray(transform, np.float64)
    rotation, shift = t[:3, :3], t[:3, 3]
    points = moved_points(rec.points, t)
    normals = (np.asarray(rec.normals, np.float64) @ rotation.T).astype(np.float32)

    def moved(keys: NDArray[np.int64]) -> NDArray[np.int64]:
        centres = cell_centers(keys, rec.observed_cell) @ rotation.T + shift
        return np.unique(cell_keys(centres, rec.observed_cell))

    return replace(rec, points=points, normals=normals, observed=moved(rec.observed),
                   occupied=moved(rec.occupied), cameras=t @ np.asarray(rec.cameras))
