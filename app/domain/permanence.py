"""Object permanence within one session: accept session objects seen consistently.

Seed 000 (eqs. 2-4) low-pass filters a detection flag over the frames in which an object
is visible: x ← a·x + (1 − a)·U, with a = 0.95 tuned for video. The same filter over
keyframes (a robot that sends a frame every 0.4 m) behaves very differently, so we use
its frame-rate-independent counterpart: a Beta-Bernoulli estimate of the detection rate
over *effective* views. Each visible frame weighs w = min(1, Δt / τ), so that thirty
frames of video within τ = 0.5 s count as one view and keyframes one each. With h the
weighted hits and n the weighted visible frames,

    permanence = (h + 1) / (n + 2)              (posterior mean under a uniform prior)

and a session object is accepted when permanence ≥ ``acceptance`` and h ≥ ``min_hits``.
Unlike the recursive filter, the result does not depend on the order of the frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class PermanenceParams:
    """Acceptance rule of the permanence filter."""

    acceptance: float = 0.3
    min_hits: float = 2.0
    view_time: float = 0.5


def view_weights(t: FloatArray, view_time: float) -> FloatArray:
    """Weight of each frame as an independent view: min(1, Δt / τ), the first frame 1."""
    if t.size == 0:
        return np.zeros(0)
    dt = np.diff(t, prepend=t[0] - view_time)
    return np.clip(dt / view_time, 0.0, 1.0)


def permanence(
    n_tracks: int,
    hit_frame: IntArray,
    hit_track: IntArray,
    visible_frame: IntArray,
    visible_track: IntArray,
    t: FloatArray,
    params: PermanenceParams,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Permanence (n_tracks,) and acceptance mask from hit and visibility pairs.

    A frame in which the track was detected counts as visible even when the visibility
    model would not have expected it.
    """
    weights = view_weights(t, params.view_time)
    n_frames = t.size
    hit_keys = np.unique(hit_track * n_frames + hit_frame)
    seen_keys = np.union1d(hit_keys, visible_track * n_frames + visible_frame)
    h = np.bincount(hit_keys // n_frames, weights=weights[hit_keys % n_frames], minlength=n_tracks)
    n = np.bincount(
        seen_keys // n_frames, weights=weights[seen_keys % n_frames], minlength=n_tracks
    )
    score = (h + 1.0) / (n + 2.0)
    return score, (score >= params.acceptance) & (h >= params.min_hits)
