"""Where a change is, in words a person knows: "near the bed".

The map has no room names, but it has furniture: large objects that stay put (probability
above one half, seed 003's static map, and a footprint of at least ``MIN_FOOTPRINT``).
A change is named by the nearest such landmark of another label, measured on the floor
(x, y), if one is within ``MAX_DISTANCE``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_FOOTPRINT = 0.5
"""Metres: the larger floor extent of a landmark (a table, a bed, a couch, a chair)."""
MAX_DISTANCE = 2.5
"""Metres on the floor from a change to the landmark that names it."""
STATIC_PROBABILITY = 0.5
NONE = -1


def landmark_rows(probability: FloatArray, size: FloatArray, present: NDArray[np.bool_],
                  min_footprint: float = MIN_FOOTPRINT) -> IntArray:
    """Rows of a map (arrays of length N; ``size`` (N, 3) metres) that can name places."""
    footprint = np.max(np.asarray(size, dtype=np.float64)[:, :2], axis=1) if len(size) else (
        np.zeros(0))
    keep = (np.asarray(present, dtype=bool) & (np.asarray(probability) > STATIC_PROBABILITY)
            & (footprint >= min_footprint))
    return np.asarray(np.flatnonzero(keep), dtype=np.int64)


def nearest(
    position: FloatArray,
    label: NDArray[np.str_],
    landmark_position: FloatArray,
    landmark_label: NDArray[np.str_],
    max_distance: float = MAX_DISTANCE,
) -> IntArray:
    """For each of N places, the index (into the K landmarks) of the nearest landmark of
    another label within ``max_distance`` on the floor, or ``NONE``.

    ``position`` (N, 3) and ``landmark_position`` (K, 3) in the map frame, metres.
    """
    n, k = len(position), len(landmark_position)
    out = np.full(n, NONE, dtype=np.int64)
    if n == 0 or k == 0:
        return out
    here = np.asarray(position, dtype=np.float64)[:, :2]
    there = np.asarray(landmark_position, dtype=np.float64)[:, :2]
    step = max(1, 4_000_000 // k)  # bounded memory for large maps
    for start in range(0, n, step):
        block = slice(start, start + step)
        dist = np.linalg.norm(here[block, None, :] - there[None, :, :], axis=2)
        dist[np.asarray(label)[block, None] == np.asarray(landmark_label)[None, :]] = np.inf
        best = np.argmin(dist, axis=1)
        found = dist[np.arange(best.size), best] <= max_distance
        out[block] = np.where(found, best, NONE)
    return out
