"""New and missing geometry between two registered sessions (DESIGN.md step 9).

Orchestrates seed 004 ("Robust and Efficient Object Change Detection by Combining Global
Semantic Information and Local Geometric Verification", Langer et al.) and seed 001
("Object Persistence in 3D for Home Robots") for one pair of clouds
already in the same frame:

1. global differencing both ways (seed 004 eq. 1), each restricted to the space the other
   session observed (:mod:`app.geometry.differencing`);
2. candidates per direction: protrusions on the horizontal supporting planes of the cloud
   (seed 004 III-A) made mostly (≥ ``protrusion_share``) of changed points are taken
   whole, with their base, which eq. 1 cuts off where it touches the support, and
   clustered together with the other changed points (Euclidean, seed 004 Table II
   0.02 m: a face of the object over the support's edge joins it). Protrusions with
   few changed points are permanent objects: eq. 1 already matched them, so local
   verification, whose overlap uses the same d, would only confirm it;
3. small and planar clusters are dropped (:mod:`app.geometry.clustering`);
4. local verification (seed 004 III-B, :mod:`app.geometry.verification`) drops the
   permanent objects that moved slightly;
5. missing and new clusters whose shape descriptors match one-to-one are one object that
   moved (seed 001 III-B and III-C, cases 2 and 3; :mod:`app.geometry.descriptors`).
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
    euclidean_clusters,
    filter_clusters,
    protrusions,
    support_height_of,
    supporting_planes,
)
from app.geometry.descriptors import DIMENSIONS, DescriptorParams, describe_all, match
from app.geometry.differencing import ObservedCloud, difference
from app.geometry.verification import VerificationParams, verify

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ChangeParams:
    """Parameters of :func:`find_changes`.

    ``d`` 0.014 m: seed 004 Table II "max. diff. dist.", the d of eq. 1 at the paper's
    1 cm reconstruction resolution (Table II "Voxblox resolution"); a point one voxel
    from the other surface plus noise still matches. ``clusters``: Table II clustering
    threshold 0.02 m and our small/planar filters; ``planes``: Table II RANSAC 0.01 m, 5°;
    ``verification``: Table II LV rows. ``protrusion_share``: a protrusion with at least
    this share of changed points is taken whole. ``match_distance``: the descriptor
    distance under which a missing and a new cluster are one moved object (views of one
    YCB object lie within 0.1-0.7 of each other, different objects 1.0-2.9).
    """

    d: float = 0.014
    clusters: ClusterParams = field(default_factory=ClusterParams)
    planes: PlaneParams = field(default_factory=PlaneParams)
    verification: VerificationParams = field(default_factory=VerificationParams)
    descriptors: DescriptorParams = field(default_factory=DescriptorParams)
    protrusion_share: float = 0.5
    match_distance: float = 0.8


@dataclass(frozen=True)
class Rejected:
    """How many candidate clusters were dropped, by reason."""

    small: int = 0
    planar: int = 0
    static: int = 0

    def __add__(self, other: Rejected) -> Rejected:
        return Rejected(
            self.small + other.small, self.planar + other.planar, self.static + other.static
        )


@dataclass(frozen=True)
class ChangeCandidates:
    """The geometric changes from a reference to a session.

    ``new``: clusters of the session absent from the reference; ``missing``: clusters of
    the reference absent from the session, where the session observed; ``moves``:
    (index into ``missing``, index into ``new``, descriptor distance) for the pairs that
    are one object that moved; ``new_overlaps`` and ``missing_overlaps``: the local
    verification overlap of each kept cluster (0 when the crop held nothing to align to);
    ``new_views`` and ``missing_views`` their view descriptors (``descriptors``), for
    re-identification against the map's appearance models.
    """

    new: list[Cluster]
    missing: list[Cluster]
    rejected: Rejected
    moves: list[tuple[int, int, float]]
    new_overlaps: list[float] = field(default_factory=list)
    missing_overlaps: list[float] = field(default_factory=list)
    new_views: FloatArray = field(default_factory=lambda: np.zeros((0, DIMENSIONS)))
    missing_views: FloatArray = field(default_factory=lambda: np.zeros((0, DIMENSIONS)))


def candidate_clusters(
    points: NDArray[np.floating],
    changed: NDArray[np.bool_],
    planes: list[SupportPlane],
    params: ChangeParams,
) -> list[Cluster]:
    """Clusters of the changed points of ``points``, whole protrusions where mostly changed."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    changed = np.asarray(changed, dtype=bool)
    clusters: list[Cluster] = []
    if not changed.any():
        return clusters
    support = np.full(len(pts), np.nan)
    for idx, level in protrusions(pts, planes, params.clusters.eps, params.planes):
        if changed[idx].mean() >= params.protrusion_share:
            support[idx] = level
    # whole protrusions and the other changed points, clustered together: the changed
    # points beside a protrusion (a face over the support's edge) belong to it
    members = np.flatnonzero(changed | ~np.isnan(support))
    for group in euclidean_clusters(pts[members], params.clusters.eps):
        rows = members[group]
        if len(rows) < params.clusters.min_points:
            clusters.append(Cluster.from_points(pts[rows]))
            continue
        heights = support[rows][~np.isnan(support[rows])]
        height = (float(np.median(heights)) if heights.size
                  else support_height_of(pts[rows], planes, params.planes))
        clusters.append(Cluster.from_points(pts[rows], support_height=height))
    return clusters


def _screen(
    clusters: list[Cluster],
    current: NDArray[np.floating],
    other: NDArray[np.floating],
    params: ChangeParams,
) -> tuple[list[Cluster], list[float], Rejected]:
    """Drop small, planar and verified-static clusters; keep the rest with their overlap."""
    plausible, counts = filter_clusters(clusters, params.clusters)
    kept: list[Cluster] = []
    overlaps: list[float] = []
    for cluster in plausible:
        result = verify(cluster, current, other, params.verification)
        if not result.static:
            kept.append(cluster)
            overlaps.append(result.overlap)
    static = len(plausible) - len(kept)
    return kept, overlaps, Rejected(counts.small, counts.planar, static)


def find_changes(
    session: ObservedCloud,
    reference: ObservedCloud,
    params: ChangeParams = ChangeParams(),
    session_planes: list[SupportPlane] | None = None,
) -> ChangeCandidates:
    """New, missing and moved geometry of ``session`` relative to ``reference``.

    Both clouds must already be registered to one frame (map, z up, metres).
    ``session_planes``: the session's supporting planes, when the caller has them.
    """
    session_pts = np.asarray(session.points, dtype=np.float64).reshape(-1, 3)
    reference_pts = np.asarray(reference.points, dtype=np.float64).reshape(-1, 3)
    new_mask = difference(session, reference, params.d)
    missing_mask = difference(reference, session, params.d)
    if session_planes is None:
        session_planes = supporting_planes(session_pts, params.planes) if new_mask.any() else []
    reference_planes = supporting_planes(reference_pts, params.planes) if missing_mask.any() else []
    new_candidates = candidate_clusters(session_pts, new_mask, session_planes, params)
    missing_candidates = candidate_clusters(reference_pts, missing_mask, reference_planes, params)
    new, new_overlaps, rejected_new = _screen(new_candidates, session_pts, reference_pts, params)
    missing, missing_overlaps, rejected_missing = _screen(
        missing_candidates, reference_pts, session_pts, params
    )
    new_views = describe_all(new, params.descriptors)
    missing_views = describe_all(missing, params.descriptors)
    moves: list[tuple[int, int, float]] = []
    if new and missing:
        # clusters too small to describe (NaN) match nothing
        moves = match(list(np.nan_to_num(missing_views, nan=1e6)),
                      list(np.nan_to_num(new_views, nan=-1e6)), params.match_distance)
    return ChangeCandidates(
        new=new,
        missing=missing,
        rejected=rejected_new + rejected_missing,
        moves=moves,
        new_overlaps=new_overlaps,
        missing_overlaps=missing_overlaps,
        new_views=new_views,
        missing_views=missing_views,
    )
