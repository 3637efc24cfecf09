"""Could a session see a place? Lines of sight from its cameras through its own surface.

A reference point with no session point near it is evidence that something is gone only
if the session could have seen it: some camera of the session had it in view, in range,
and nothing the session reconstructed stood between the camera and the point (CONTRACT.md:
a place "not hidden behind something nearer"). The observed-space grid
(``reconstruction``) answers this at its coarse cell; here it is answered per point,
against the session's surface points: the line from each camera to the point is sampled
every ``step`` and blocked where a surface point lies within ``clearance`` of it (short
of the point itself). A table edge hidden by a bottle just put in front of it is then
not "missing". Seed 004 ("Robust and Efficient Object Change Detection ...", section
III-A) discards differences in space that was not visible for the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.geometry.reconstruction import Reconstruction

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SightParams:
    """``step`` and ``clearance`` (m) sample the line and decide what blocks it;
    ``stop_short`` (m) leaves out the last stretch before the point (its own surface and
    its neighbours); at most ``max_cameras`` and ``max_points`` are tried."""

    step: float = 0.015
    clearance: float = 0.012
    stop_short: float = 0.04
    max_cameras: int = 40
    max_points: int = 48


def in_view(points: FloatArray, rec: Reconstruction,
            world2cam: FloatArray | None = None) -> NDArray[np.bool_]:
    """(M, F): point m projects into frame f's image within its depth range.
    ``world2cam``: the inverses of ``rec.cameras``, when testing several point sets."""
    if not len(rec.cameras):
        return np.zeros((len(points), 0), bool)
    inverse = np.linalg.inv(rec.cameras) if world2cam is None else world2cam  # (F, 4, 4)
    local = np.einsum("fij,mj->mfi", inverse[:, :3, :3], points) + inverse[:, :3, 3]
    z = local[..., 2]
    fx, fy, cx, cy, w, h = (rec.intrinsics[:, k] for k in range(6))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * local[..., 0] / z + cx
        v = fy * local[..., 1] / z + cy
    lo, hi = rec.depth_range
    return np.asarray((z >= lo) & (z <= hi) & (u >= 0) & (u < w) & (v >= 0) & (v < h))


@dataclass(frozen=True)
class Sightlines:
    """What every cluster's test needs of one reconstruction, built once: the k-d tree of
    its surface and the inverses of its cameras."""

    tree: cKDTree
    world2cam: FloatArray

    @classmethod
    def of(cls, rec: Reconstruction) -> Sightlines:
        world2cam = np.asarray(np.linalg.inv(rec.cameras) if len(rec.cameras)
                               else np.zeros((0, 4, 4)), np.float64)
        return cls(cKDTree(np.asarray(rec.points, np.float64)), world2cam)


def clear_share(points: NDArray[np.floating], rec: Reconstruction,
                params: SightParams = SightParams(), sight: Sightlines | None = None) -> float:
    """The share of ``points`` (a cluster, in ``rec``'s frame) that some camera of ``rec``
    had in view with a clear line of sight; 0 for an empty cluster or no cameras.
    ``sight``: ``Sightlines.of(rec)``, when testing several clusters."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if not len(pts) or not len(rec.cameras):
        return 0.0
    if len(pts) > params.max_points:
        pts = pts[np.linspace(0, len(pts) - 1, params.max_points).astype(int)]
    sight = sight if sight is not None else Sightlines.of(rec)
    view = in_view(pts, rec, sight.world2cam)
    cams = np.flatnonzero(view.any(axis=0))
    if cams.size > params.max_cameras:
        cams = cams[np.linspace(0, cams.size - 1, params.max_cameras).astype(int)]
    m, f = np.nonzero(view[:, cams])
    if not m.size:
        return 0.0
    origin = rec.cameras[cams[f], :3, 3]
    target = pts[m]
    length = np.linalg.norm(target - origin, axis=1)
    reach = np.maximum(length - params.stop_short, 0.0)
    steps = int(np.ceil(reach.max() / params.step)) + 1
    t = np.arange(steps) * params.step  # (S,)
    valid = t[None, :] <= reach[:, None]  # (P, S)
    direction = (target - origin) / np.maximum(length, 1e-9)[:, None]
    samples = origin[:, None, :] + t[None, :, None] * direction[:, None, :]
    hit, _ = sight.tree.query(samples[valid], k=1, distance_upper_bound=params.clearance)
    blocked = np.zeros(valid.shape, bool)
    blocked[valid] = np.isfinite(hit)
    clear = ~blocked.any(axis=1)
    seen = np.zeros(len(pts), bool)
    np.logical_or.at(seen, m, clear)
    return float(seen.mean())
