"""Compact things standing on a session's supporting planes (seed 004 section III-A).

Seed 004 ("Robust and Efficient Object Change Detection by Combining Global Semantic
Information and Local Geometric Verification") takes its candidates from the points that
protrude from horizontal supporting planes. Applied to a whole session (not only to the
changed points) they are the session's *segments*: the geometry that may be an object.
The map keeps them as latent ``unknown`` objects (``app.domain.geometric_objects``) so
that when one disappears later, the diff can say that something there is gone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from app.geometry.clustering import (
    Cluster,
    ClusterParams,
    PlaneParams,
    SupportPlane,
    filter_clusters,
    protrusions,
    supporting_planes,
)


@dataclass(frozen=True)
class SegmentParams:
    """``max_extent`` (m): larger protrusions (a chair back, a cabinet) are furniture,
    not a thing on a support; ``clusters``/``planes`` as for the change candidates."""

    max_extent: float = 0.6
    clusters: ClusterParams = field(default_factory=ClusterParams)
    planes: PlaneParams = field(default_factory=PlaneParams)


def segments(points: NDArray[np.floating], params: SegmentParams = SegmentParams(),
             planes: list[SupportPlane] | None = None) -> list[Cluster]:
    """The compact, non-planar protrusions of ``points`` (N, 3) over horizontal planes
    (``planes``: the supporting planes of ``points``, when the caller has them)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < params.planes.min_inliers:
        return []
    if planes is None:
        planes = supporting_planes(pts, params.planes)
    found = [Cluster.from_points(pts[idx], support_height=height)
             for idx, height in protrusions(pts, planes, params.clusters.eps, params.planes)]
    kept, _ = filter_clusters(found, params.clusters)
    return [c for c in kept if float(c.size.max()) <= params.max_extent]
