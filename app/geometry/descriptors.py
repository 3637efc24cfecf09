"""Shape descriptors for re-identifying a moved object (seed 001 section III-B).

"Object Persistence in 3D for Home Robots" (seed 001), section III-B, describes each
view of each changed region by a global 3D histogram descriptor (VFH, 308 bins), matches
new views to all stored views of the known objects by nearest neighbour with a distance
threshold, and merges the views of an object over time, so that its appearance model
grows as it is seen from new sides.

Our global view descriptor (VFH is not in open3d) concatenates three blocks, each
weighted so that it spans a comparable range:

1. the mean FPFH of the view (open3d ``compute_fpfh_feature``, 33 bins: three 11-bin
   histograms of the Darboux-frame angles between neighbouring normals), divided by 100
   so each 11-bin histogram sums to 1: local surface shape (flat, edged, curved);
2. the D2 shape distribution: a 16-bin histogram of the distances between pairs of
   points, divided by the largest one (Osada et al.), summing to 1: global shape,
   independent of size;
3. the gravity-aligned box extents (length, width, height) in decimetres: size, which the
   first two blocks ignore. Height is the most view-independent of the three for an
   object standing on a support.

Points are first reduced to a 5 mm voxel grid, so that density does not change the
descriptor; normals are estimated (2 cm radius) and oriented away from the view's
centroid, so that the FPFH angles do not depend on the sensor side. The distance between
two descriptors is Euclidean. The growing per-object models of the service are
``app.domain.appearance``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist, pdist

from app.geometry.clustering import Cluster, gravity_aligned_box
from app.geometry.open3d_import import open3d

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DescriptorParams:
    """Descriptor construction (see the module docstring); all our choices, metres."""

    voxel: float = 0.005
    normal_radius: float = 0.02
    fpfh_radius: float = 0.05
    fpfh_max_nn: int = 100
    d2_bins: int = 16
    d2_max_points: int = 600
    fpfh_weight: float = 1.0
    d2_weight: float = 2.0
    size_unit: float = 0.1


DIMENSIONS = 33 + DescriptorParams.d2_bins + 3


def describe(
    cluster: Cluster | NDArray[np.floating], params: DescriptorParams = DescriptorParams()
) -> FloatArray:
    """The global view descriptor (33 + ``d2_bins`` + 3,) of one view of one object."""
    o3d = open3d()
    pts = np.asarray(cluster.points if isinstance(cluster, Cluster) else cluster, np.float64)
    pts = pts.reshape(-1, 3)
    if len(pts) < 4:
        raise ValueError(f"a descriptor needs at least 4 points, got {len(pts)}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts - pts.mean(axis=0)))
    cloud = cloud.voxel_down_sample(params.voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(params.normal_radius, 30))
    xyz = np.asarray(cloud.points)
    normals = np.asarray(cloud.normals)
    flip = np.sum(normals * (xyz - xyz.mean(axis=0)), axis=1) < 0
    normals[flip] *= -1
    cloud.normals = o3d.utility.Vector3dVector(normals)
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(params.fpfh_radius, params.fpfh_max_nn)
    )
    local = np.asarray(fpfh.data).mean(axis=1) / 100.0
    step = max(1, len(xyz) // params.d2_max_points)
    pair = pdist(xyz[::step])
    d2, _ = np.histogram(pair / max(pair.max(), 1e-9), bins=params.d2_bins, range=(0, 1))
    d2 = d2 / max(d2.sum(), 1)
    _, size, _ = gravity_aligned_box(pts)
    return np.concatenate(
        [params.fpfh_weight * local, params.d2_weight * d2, size / params.size_unit]
    )


def describe_all(
    clusters: list[Cluster], params: DescriptorParams = DescriptorParams()
) -> FloatArray:
    """(K, DIMENSIONS) descriptors of ``clusters``; NaN rows for clusters too small to
    describe (fewer than 4 points)."""
    out = np.full((len(clusters), DIMENSIONS), np.nan)
    for k, cluster in enumerate(clusters):
        if len(cluster.points) >= 4:
            out[k] = describe(cluster, params)
    return out


def match(
    missing: list[FloatArray], new: list[FloatArray], max_distance: float
) -> list[tuple[int, int, float]]:
    """One-to-one pairs (i, j, distance) of missing and new views closer than ``max_distance``.

    The assignment minimises the total descriptor distance (scipy
    ``linear_sum_assignment``); pairs beyond the threshold are left out, so a missing
    object with no look-alike stays missing (seed 001 section III-C, cases 1 and 4).
    """
    if not missing or not new:
        return []
    cost = cdist(np.stack(missing), np.stack(new))
    rows, cols = linear_sum_assignment(cost)
    return [
        (int(i), int(j), float(cost[i, j]))
        for i, j in zip(rows, cols, strict=True)
        if cost[i, j] <= max_distance
    ]
