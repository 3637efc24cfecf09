"""Probability of finding an object again where it was mapped (seed 003, section IV-V).

p is the probability that object i is found again at its mapped place. With c the
detection confidence p(o_i | I_k), ξ the detector's false-negative term (0 in the paper)
and s the centroid similarity between two sessions:

* new object, eq. (1):             p_0 = 0.5 · c
* similarity, eq. (4):             s = 1 / (1 + ‖c_m − c_{m−1}‖₂)
* seen again (active), eq. (3):    p_m = (s · c + ξ + p_{m−1}) / 2
* expected, not seen (inactive), eq. (5): p_m = (ξ + p_{m−1}) / 2
* not expected (unknown):          p_m = p_{m−1}

The paper takes ξ = 0; ``map_update.MapParams.xi`` documents the value we use. On top of
these equations, ``departure_cap`` bounds p for objects that have been found away from
their place, so that the static map (p > 0.5) keeps only objects that stay put.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

INITIAL_FACTOR = 0.5


def initial_probability(confidence: FloatArray) -> FloatArray:
    """Seed 003 eq. (1): p_0 = 0.5 · p(o_i | I_k)."""
    return INITIAL_FACTOR * np.asarray(confidence, dtype=np.float64)


def similarity(center_now: FloatArray, center_before: FloatArray) -> FloatArray:
    """Seed 003 eq. (4): s = 1 / (1 + ‖c_m − c_{m−1}‖₂), row-wise for (N, 3) arrays."""
    d = np.linalg.norm(np.atleast_2d(center_now) - np.atleast_2d(center_before), axis=1)
    return np.asarray(1.0 / (1.0 + d), dtype=np.float64)


def seen_again(
    previous: FloatArray, confidence: FloatArray, s: FloatArray, xi: float = 0.0
) -> FloatArray:
    """Seed 003 eq. (3): p_m = (s · c + ξ + p_{m−1}) / 2, clipped to [0, 1]."""
    return np.clip((s * confidence + xi + previous) / 2.0, 0.0, 1.0)


def not_seen(previous: FloatArray, xi: float = 0.0) -> FloatArray:
    """Seed 003 eq. (5): p_m = (ξ + p_{m−1}) / 2."""
    return np.clip((xi + np.asarray(previous, dtype=np.float64)) / 2.0, 0.0, 1.0)


def departure_cap(departures: NDArray[np.int64]) -> FloatArray:
    """Upper bound 1 / (1 + k) on p for an object seen to have left its place k times.

    Not in seed 003, and applied on top of eqs. (3)-(5), which it leaves unchanged. Eq. (3)
    halves the weight of the past at every session, so two or three sightings at a new
    place erase a move: a chair moved last week ends up as "static" (p > 0.5, the seed's
    static map) as the sofa that never moved. A robot should keep knowing which objects
    move. After k departures (the object found away from its place) we bound p by
    1 / (1 + k): one departure puts it at even odds at best, so it leaves the static map,
    and further departures push it lower; objects that never left are not affected.
    """
    return np.asarray(1.0 / (1.0 + np.asarray(departures, dtype=np.float64)), dtype=np.float64)
