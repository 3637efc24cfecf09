"""How likely the session's detector was to see an object that is there.

Seed 003 calls an object *inactive* when it was expected and not detected, and keeps the
detector's false negatives in a single term ξ (eqs. 3, 5). A detector misses more often
at a distance and on small things, so "expected in two frames and not detected" means
little for a cup four metres away and a lot for a sofa one metre away. Before calling an
object missing we therefore ask how probable it is that the detector would have missed
it in every view, were it there.

The detection rate is calibrated on the session itself: for every map object that the
session found again at its place, each frame with its place in view is a trial, and a
detection of it in that frame a success. Trials are binned by range and by object size
(small / large), with a uniform Beta prior per bin, so the estimate follows this robot,
this detector and this house, and needs no constants from a data sheet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class DetectionRateParams:
    """Range bins (m), the small-object extent (m), and the prior of every bin."""

    range_edges: tuple[float, ...] = (1.5, 2.5, 3.25)
    small_extent: float = 0.3
    prior_hits: float = 1.0
    prior_misses: float = 1.0
    floor: float = 0.05
    ceiling: float = 0.95


@dataclass(frozen=True)
class DetectionRate:
    """Per-bin detection probability: ``rate[size_class, range_bin]``."""

    rate: FloatArray
    params: DetectionRateParams

    def bins(self, distance: FloatArray, largest_extent: FloatArray) -> tuple[IntArray, IntArray]:
        """(size class, range bin) of each trial."""
        range_bin = np.searchsorted(np.asarray(self.params.range_edges), distance)
        size_class = (np.asarray(largest_extent) >= self.params.small_extent).astype(np.int64)
        return size_class.astype(np.int64), range_bin.astype(np.int64)

    def probability(self, distance: FloatArray, largest_extent: FloatArray) -> FloatArray:
        """p(detected | in view, there) of each trial."""
        size_class, range_bin = self.bins(distance, largest_extent)
        return np.asarray(self.rate[size_class, range_bin], dtype=np.float64)


def calibrate(
    distance: FloatArray,
    largest_extent: FloatArray,
    detected: BoolArray,
    weight: FloatArray,
    params: DetectionRateParams,
) -> DetectionRate:
    """Posterior-mean detection rate per bin from weighted trials (K,) of found objects."""
    n_bins = len(params.range_edges) + 1
    empty = DetectionRate(np.zeros((2, n_bins)), params)
    size_class, range_bin = empty.bins(np.asarray(distance), np.asarray(largest_extent))
    key = size_class * n_bins + range_bin
    w = np.asarray(weight, dtype=np.float64)
    success = w * np.asarray(detected, dtype=np.float64)
    hits = np.bincount(key, weights=success, minlength=2 * n_bins)
    trials = np.bincount(key, weights=w, minlength=2 * n_bins)
    rate = (hits + params.prior_hits) / (trials + params.prior_hits + params.prior_misses)
    rate = np.clip(rate, params.floor, params.ceiling).reshape(2, n_bins)
    return DetectionRate(rate, params)


def miss_probability(
    rate: DetectionRate,
    point: IntArray,
    distance: FloatArray,
    largest_extent: FloatArray,
    weight: FloatArray,
    n_points: int,
) -> FloatArray:
    """Per point (n_points,): Π over its views of (1 − p_detect), views weighted by ``weight``.

    ``point``, ``distance``, ``largest_extent`` and ``weight`` are row-aligned over the
    views (K,). A point without views gets 1 (nothing could have been seen).
    """
    p = rate.probability(distance, largest_extent)
    log_miss = np.bincount(
        point, weights=np.asarray(weight) * np.log1p(-p), minlength=n_points
    )
    return np.asarray(np.exp(log_miss), dtype=np.float64)
