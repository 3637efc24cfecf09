"""Global differencing of two registered clouds (seed 004 eq. 1; DESIGN.md step 9).

"Robust and Efficient Object Change Detection by Combining Global Semantic Information and
Local Geometric Verification" (Langer et al.), section III-B, eq. 1:

    D = {c | c ∈ C ∧ ∄ s ∈ S, ‖c − s‖ < d}

the points of cloud C with no point of cloud S within ``d``. Applied both ways, it gives
the geometry that appeared (session minus reference) and the geometry that disappeared
(reference minus session). A point only counts where the *other* session observed its
place (free or occupied): an absent neighbour in space the other session never saw is
no evidence of a change. "Object Persistence in 3D for Home Robots" (seed 001,
section III-A) differences the occupied voxels of two days the same way.

Both clouds are in the same (map) frame, metres, z up; registration happens before.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


class ObservedCloud(Protocol):
    """A fused session: surface points and normals, and which places it observed."""

    @property
    def points(self) -> NDArray[np.floating]:
        """(N, 3) surface points in the map frame, metres."""
        ...

    @property
    def normals(self) -> NDArray[np.floating]:
        """(N, 3) unit normals of ``points``."""
        ...

    def is_observed(self, xyz: NDArray[np.floating]) -> NDArray[np.bool_]:
        """(M,) whether the session saw each place of ``xyz`` (M, 3), free or occupied."""
        ...


def unmatched(
    points: NDArray[np.floating], others: NDArray[np.floating], d: float
) -> NDArray[np.bool_]:
    """(N,) mask of ``points`` with no point of ``others`` closer than ``d`` (seed 004 eq. 1)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    others = np.asarray(others, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    if len(others) == 0:
        return np.ones(len(points), dtype=bool)
    distance, _ = cKDTree(others).query(points, k=1, distance_upper_bound=d)
    return np.asarray(distance >= d)


def difference(a: ObservedCloud, b: ObservedCloud, d: float) -> NDArray[np.bool_]:
    """(N_a,) mask of the points of ``a`` absent from ``b`` (eq. 1) where ``b`` observed.

    ``difference(session, reference, d)`` marks new geometry; ``difference(reference,
    session, d)`` marks missing geometry, counted only inside the space the session saw.
    """
    if d <= 0:
        raise ValueError(f"difference distance d must be positive, got {d}")
    mask = unmatched(a.points, b.points, d)
    if mask.any():
        candidates = np.flatnonzero(mask)
        seen = np.asarray(b.is_observed(np.asarray(a.points)[candidates]), dtype=bool)
        mask[candidates[~seen]] = False
    return mask


def symmetric_difference(
    session: ObservedCloud, reference: ObservedCloud, d: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Both directions of :func:`difference`: (new over session, missing over reference)."""
    return difference(session, reference, d), difference(reference, session, d)
