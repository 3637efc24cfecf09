"""Clusters of changed points, and protrusions on supporting planes (DESIGN.md step 9).

Two sources of object candidates, both from "Robust and Efficient Object Change Detection
by Combining Global Semantic Information and Local Geometric Verification" (Langer et al.,
seed 004):

- Euclidean clustering of the points that global differencing (eq. 1) left, with small and
  planar clusters removed, as the Metaroom baseline does (section V-B) and as "Object
  Persistence in 3D for Home Robots" (seed 001, section III-A) does with
  its voxel differences;
- protrusions on horizontal supporting planes (section III-A): horizontal planes found by
  RANSAC (Table II: 0.01 m distance, 5° angle), the points above them within a height
  band, clustered.

Euclidean clustering (seed 004's [12], Rusu's) joins any two points closer than ``eps``;
it is DBSCAN with one point per core, computed here as the connected components of the
``eps``-neighbour graph (scipy), which is exact and deterministic.

Frames: map frame, metres, z up (gravity). A cluster's box is gravity-aligned: yaw about
z, extents ``size = (length, width, height)`` with length ≥ width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class Cluster:
    """One candidate object: its points and gravity-aligned box.

    ``centroid`` is the centre of the box (not the mean of the points, which leans towards
    the side the camera saw); ``size`` is (length, width, height) with length along
    ``yaw`` (radians about map z, in (-π/2, π/2]); ``support_height`` is the z of the
    horizontal plane it stands on, when one was found.
    """

    points: FloatArray
    centroid: FloatArray
    size: FloatArray
    yaw: float
    support_height: float | None = None

    @classmethod
    def from_points(
        cls, points: NDArray[np.floating], support_height: float | None = None
    ) -> Cluster:
        """The cluster of ``points`` (K, 3), K ≥ 1, with its gravity-aligned box."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            raise ValueError("a cluster needs at least one point")
        centre, size, yaw = gravity_aligned_box(pts)
        return cls(pts, centre, size, yaw, support_height)

    def __repr__(self) -> str:
        c, s = np.round(self.centroid, 3), np.round(self.size, 3)
        return f"Cluster({len(self.points)} points, centroid={c}, size={s}, yaw={self.yaw:.2f})"


@dataclass(frozen=True)
class ClusterParams:
    """Clustering and filtering thresholds.

    ``eps``: seed 004 Table II clustering distance threshold, 0.02 m. ``min_points`` and
    ``min_extent``: a cluster smaller than 50 points (a 5 × 10 cm patch at 1 cm spacing,
    seed 004's Voxblox resolution) or whose largest extent is under 3 cm is noise.
    ``planarity``: a cluster whose smallest covariance eigenvalue is under this share of the
    middle one is a flat patch (σ_min < 0.1 σ_mid): a sheet, or a wall misregistered.
    """

    eps: float = 0.02
    min_points: int = 50
    min_extent: float = 0.03
    planarity: float = 0.01


@dataclass(frozen=True)
class FilterCounts:
    """How many clusters a filter dropped, by reason."""

    small: int = 0
    planar: int = 0


@dataclass(frozen=True, eq=False)
class SupportPlane:
    """A horizontal plane (z = ``height``) and its footprint on a 2D grid of ``cell``."""

    height: float
    normal: FloatArray
    footprint: NDArray[np.bool_]
    origin: FloatArray
    cell: float

    def covers(self, xy: NDArray[np.floating]) -> NDArray[np.bool_]:
        """(M,) whether each (x, y) lies over the plane's (hole-filled) footprint."""
        ij = np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.cell).astype(int)
        shape = np.array(self.footprint.shape)
        inside = np.all((ij >= 0) & (ij < shape), axis=1)
        out = np.zeros(len(ij), dtype=bool)
        out[inside] = self.footprint[ij[inside, 0], ij[inside, 1]]
        return out


@dataclass(frozen=True)
class PlaneParams:
    """Supporting plane search: seed 004 Table II RANSAC 0.01 m and 5°, and our choices.

    ``voxel``: RANSAC runs on a 2 cm voxel grid of the cloud, then inliers are taken from
    the full cloud. ``min_inliers`` on that grid (100 cells ≈ 0.04 m²). Protrusions are
    points from ``min_height`` to ``max_height`` above a plane and over its footprint
    (cells of ``cell``). The footprint is opened (a wall crossing the plane's height
    leaves a line of inliers one cell wide, which is no support), then closed and its
    holes filled (the objects on a table hide the table under them).
    """

    distance_threshold: float = 0.01
    angle_threshold_deg: float = 5.0
    voxel: float = 0.02
    min_inliers: int = 100
    max_planes: int = 16
    ransac_iterations: int = 500
    min_height: float = 0.01
    max_height: float = 0.5
    cell: float = 0.05
    closing_cells: int = 2
    seed: int = 0


def gravity_aligned_box(points: NDArray[np.floating]) -> tuple[FloatArray, FloatArray, float]:
    """(centre (3,), size (3,), yaw) of the smallest-area yaw-rotated box around ``points``.

    The rectangle of least area in x, y has a side along an edge of the convex hull
    (rotating calipers); every hull edge direction is tried at once.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    xy = pts[:, :2]
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        hull = xy
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2))
    if len(angles) == 0:
        angles = np.zeros(1)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    u = hull[None, :, 0] * c + hull[None, :, 1] * s
    v = -hull[None, :, 0] * s + hull[None, :, 1] * c
    extent_u, extent_v = u.max(axis=1) - u.min(axis=1), v.max(axis=1) - v.min(axis=1)
    k = int(np.argmin(extent_u * extent_v))
    yaw = float(angles[k])
    mid_u, mid_v = (u[k].max() + u[k].min()) / 2, (v[k].max() + v[k].min()) / 2
    length, width = float(extent_u[k]), float(extent_v[k])
    if width > length:
        length, width, yaw = width, length, yaw + np.pi / 2
    if yaw > np.pi / 2:
        yaw -= np.pi
    cy, sy = np.cos(angles[k]), np.sin(angles[k])
    centre_xy = np.array([mid_u * cy - mid_v * sy, mid_u * sy + mid_v * cy])
    z_lo, z_hi = pts[:, 2].min(), pts[:, 2].max()
    centre = np.array([centre_xy[0], centre_xy[1], (z_lo + z_hi) / 2])
    return centre, np.array([length, width, z_hi - z_lo]), yaw


MAX_SAMPLE = 256
"""Points kept of a cluster for its map sighting (``point_sample``): enough to draw its
shape, few enough to store with every sighting (about 6 kB of JSON)."""


def point_sample(points: NDArray[np.floating], limit: int = MAX_SAMPLE) -> FloatArray:
    """At most ``limit`` of ``points`` (K, 3), rounded to 1 mm, in lexicographic order.

    Deterministic and independent of the points' order, so that a run and its replay
    store the same sample to the bit: the points are rounded to whole millimetres (exact
    integers from then on) and deduplicated; past ``limit``, one point per cell (the
    first in order) of a cubic grid with at most ``limit`` occupied cells, its cell the
    smallest whole number of millimetres that a bisection finds, which spreads the sample
    over the shape (a long thin cluster as well as a compact one).
    """
    mm = np.unique(np.round(np.asarray(points, np.float64).reshape(-1, 3) * 1000.0)
                   .astype(np.int64), axis=0)
    if len(mm) > limit:
        def firsts(cell: int) -> IndexArray:
            return np.asarray(np.unique(np.floor_divide(mm, cell), axis=0,
                                        return_index=True)[1], np.int64)

        fine, coarse = 1, int((mm.max(axis=0) - mm.min(axis=0)).max()) + 1  # 1: one cell
        while coarse - fine > 1:
            mid = (fine + coarse) // 2
            fine, coarse = (fine, mid) if len(firsts(mid)) <= limit else (mid, coarse)
        mm = mm[np.sort(firsts(coarse))]
    out: FloatArray = mm / 1000.0
    return out


def euclidean_clusters(points: NDArray[np.floating], eps: float) -> list[IndexArray]:
    """Index arrays of the Euclidean clusters of ``points`` (gap ``eps``), largest first."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    if n == 0:
        return []
    pairs = cKDTree(pts).query_pairs(eps, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), (n, n))
    _, labels = connected_components(graph, directed=False)
    order = np.argsort(labels, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)
    return sorted(groups, key=len, reverse=True)


def is_planar(points: NDArray[np.floating], planarity: float) -> bool:
    """Whether the smallest covariance eigenvalue is under ``planarity`` × the middle one."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 4:
        return False
    eig = np.linalg.eigvalsh(np.cov(pts.T))
    return bool(eig[0] < planarity * max(eig[1], 1e-12))


def rejection_reason(cluster: Cluster, params: ClusterParams) -> str | None:
    """``"small"``, ``"planar"`` or ``None`` when the cluster is a plausible object."""
    if len(cluster.points) < params.min_points or float(cluster.size.max()) < params.min_extent:
        return "small"
    if is_planar(cluster.points, params.planarity):
        return "planar"
    return None


def filter_clusters(
    clusters: list[Cluster], params: ClusterParams
) -> tuple[list[Cluster], FilterCounts]:
    """The clusters that are neither small nor planar, and how many of each were dropped."""
    kept: list[Cluster] = []
    small = planar = 0
    for cluster in clusters:
        reason = rejection_reason(cluster, params)
        if reason is None:
            kept.append(cluster)
        elif reason == "small":
            small += 1
        else:
            planar += 1
    return kept, FilterCounts(small=small, planar=planar)


def supporting_planes(
    points: NDArray[np.floating], params: PlaneParams = PlaneParams()
) -> list[SupportPlane]:
    """Horizontal planes of ``points`` by repeated RANSAC, highest first (seed 004 III-A).

    Each RANSAC plane is removed before the next is searched; planes whose normal is more
    than ``angle_threshold_deg`` from z (walls, box faces) are removed and not kept.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < params.min_inliers:
        return []
    grid = voxel_centres(pts, params.voxel)
    cos_max = np.cos(np.radians(params.angle_threshold_deg))
    rng = np.random.default_rng(params.seed)  # the same cloud always gives the same planes
    planes: list[SupportPlane] = []
    for _ in range(params.max_planes):
        if len(grid) < params.min_inliers:
            break
        normal, inliers = ransac_plane(grid, params.distance_threshold,
                                       params.ransac_iterations, rng)
        if len(inliers) < params.min_inliers:
            break
        if abs(normal[2]) >= cos_max:
            # a level plane: a slightly tilted model can touch two tables metres apart
            # at different heights; keep the densest height, leave the rest for later
            inliers = _level(grid, inliers, params.distance_threshold)
            planes.append(_support_plane(pts, grid[inliers], params))
        grid = np.delete(grid, inliers, axis=0)
    return sorted(planes, key=lambda p: p.height, reverse=True)


def _level(grid: FloatArray, inliers: IndexArray, threshold: float) -> IndexArray:
    """The points of ``grid`` within ``threshold`` of the densest height among
    ``inliers`` (1 cm bins): the plane as a level one."""
    z = grid[inliers, 2]
    bins = np.floor(z / 0.01).astype(np.int64)
    values, counts = np.unique(bins, return_counts=True)
    peak = z[bins == values[np.argmax(counts)]]
    height = float(np.median(peak))
    return np.flatnonzero(np.abs(grid[:, 2] - height) <= threshold)


def voxel_centres(points: FloatArray, voxel: float) -> FloatArray:
    """The mean of the points of each occupied voxel, in voxel order (deterministic)."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, points)
    return np.asarray(sums / counts[:, None], dtype=np.float64)


def ransac_plane(points: FloatArray, threshold: float, iterations: int,
                 rng: np.random.Generator, chunk: int = 64, score_points: int = 4000
                 ) -> tuple[FloatArray, IndexArray]:
    """The plane through three of ``points`` with the most inliers (distance ≤
    ``threshold``) over ``iterations`` random triples: its unit normal and the inliers.
    Candidates are scored on at most ``score_points`` of the points (a random subset: the
    ranking of planes with thousands of inliers does not need them all), the winner's
    inliers taken from all. Seeded numpy, so unlike open3d's ``segment_plane`` (its own
    generator, several threads) the same input always gives the same plane."""
    n = len(points)
    scored = points if n <= score_points else points[rng.choice(n, score_points, replace=False)]
    best_count, best_normal, best_offset = -1, np.array([0.0, 0.0, 1.0]), 0.0
    for start in range(0, iterations, chunk):
        k = min(chunk, iterations - start)
        triples = points[rng.integers(0, n, size=(k, 3))]  # (k, 3, 3)
        normal = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
        norm = np.linalg.norm(normal, axis=1)
        ok = norm > 1e-12
        if not ok.any():
            continue
        normal = normal[ok] / norm[ok, None]
        offset = -np.einsum("kj,kj->k", normal, triples[ok, 0])
        counts = (np.abs(scored @ normal.T + offset) <= threshold).sum(axis=0)
        i = int(np.argmax(counts))
        if counts[i] > best_count:
            best_count, best_normal, best_offset = int(counts[i]), normal[i], float(offset[i])
    inliers = np.flatnonzero(np.abs(points @ best_normal + best_offset) <= threshold)
    return best_normal, inliers


def _support_plane(
    points: FloatArray, grid_inliers: FloatArray, params: PlaneParams
) -> SupportPlane:
    """The plane through the RANSAC inliers, refit on the full cloud, with its footprint."""
    height0 = float(np.median(grid_inliers[:, 2]))
    band = np.abs(points[:, 2] - height0) < params.distance_threshold
    inliers = points[band] if band.sum() >= 3 else grid_inliers
    height = float(np.median(inliers[:, 2]))
    origin = inliers[:, :2].min(axis=0) - (params.closing_cells + 1) * params.cell
    ij = np.floor((inliers[:, :2] - origin) / params.cell).astype(int)
    shape = ij.max(axis=0) + params.closing_cells + 2
    footprint = np.zeros(shape, dtype=bool)
    footprint[ij[:, 0], ij[:, 1]] = True
    footprint = ndimage.binary_opening(footprint)
    footprint = ndimage.binary_closing(footprint, iterations=params.closing_cells)
    footprint = ndimage.binary_fill_holes(footprint)
    return SupportPlane(height, np.array([0.0, 0.0, 1.0]), footprint, origin, params.cell)


def plane_below(
    planes: list[SupportPlane], xyz: NDArray[np.floating], params: PlaneParams = PlaneParams()
) -> NDArray[np.intp]:
    """(M,) index of the highest plane each point stands over within the height band, or -1."""
    pts = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    which = np.full(len(pts), -1, dtype=np.intp)
    for k in range(len(planes) - 1, -1, -1):
        plane = planes[k]
        h = pts[:, 2] - plane.height
        above = (h > params.min_height) & (h <= params.max_height)
        if above.any():
            idx = np.flatnonzero(above)
            which[idx[plane.covers(pts[idx, :2])]] = k
    return which


def protrusions(
    points: NDArray[np.floating],
    planes: list[SupportPlane],
    eps: float = ClusterParams.eps,
    params: PlaneParams = PlaneParams(),
) -> list[tuple[IndexArray, float]]:
    """Clusters of the points above the supporting planes: (indices, support height)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    which = plane_below(planes, pts, params)
    idx = np.flatnonzero(which >= 0)
    out: list[tuple[IndexArray, float]] = []
    # clustered together: an object over two planes (a box top under its upper half)
    # is one protrusion, standing on the plane under most of it
    for group in euclidean_clusters(pts[idx], eps):
        members = idx[group]
        out.append((members, planes[int(np.bincount(which[members]).argmax())].height))
    return out


def support_height_of(
    cluster_points: NDArray[np.floating],
    planes: list[SupportPlane],
    params: PlaneParams = PlaneParams(),
) -> float | None:
    """The height of the plane under most of ``cluster_points``, or ``None``."""
    which = plane_below(planes, cluster_points, params)
    which = which[which >= 0]
    if len(which) == 0:
        return None
    return planes[int(np.bincount(which).argmax())].height
