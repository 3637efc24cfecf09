"""Object permanence within one session: accept session objects seen consistently.

Seed 000 (eqs. 2-4) low-pass filters a detection flag over the frames in which an object
is visible, x ← a·x + (1 − a)·U (eq. 2, U = 1 when detected), keeps x when the object is
out of view (eq. 3), and accepts an object whose x passes ``acc`` (0.85 with a = 0.95 at
video rate). The same filter over keyframes (a robot that sends a frame every 0.4 m)
behaves very differently: at a = 0.95 an object needs some 37 consecutive detections to
pass 0.85, which a keyframe robot never gives. We use the filter's frame-rate-independent
counterpart instead, a Beta-Bernoulli estimate of the detection rate over *effective*
views:

* each frame weighs w = min(1, Δt / τ) as an independent view, so that the thirty frames
  of one second of video count as 1/τ views and keyframes one each (τ = ``view_time``);
* with h the weighted frames in which the object was detected and n the weighted frames
  in which it was visible (a detection counts as visible),

      permanence = (h + 1) / (n + 2)            (posterior mean under a uniform prior)

  which, like eq. 2, rises with every detection in view and falls with every miss in
  view, and, like eq. 3, ignores the frames where the object is out of view;
* an object is accepted when permanence ≥ ``acceptance`` and its confidence-weighted
  evidence Σ w·c over its detections reaches ``min_evidence``. The evidence term plays the
  role of seed 003's confidence threshold (0.7 on single detections) without throwing
  away detections: two confident views accept an object, a pair of weak detections
  (typical of a spurious detection or a reflection that keeps coming back) does not.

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
    """Acceptance rule of the permanence filter.

    ``acceptance`` is the threshold on the Beta-Bernoulli detection rate,
    ``min_evidence`` the minimum Σ w·c over a track's detections (views times confidence),
    ``view_time`` τ in seconds: frames closer than τ share one view.
    """

    acceptance: float = 0.34
    min_evidence: float = 1.2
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
    hit_confidence: FloatArray | None = None,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Permanence (n_tracks,) and acceptance mask from hit and visibility pairs.

    ``hit_frame``/``hit_track`` (H,) are the detections, ``hit_confidence`` (H,) their
    confidences (1 when omitted); ``visible_frame``/``visible_track`` (V,) the frames in
    which each track's place was in view. A frame in which the track was detected counts
    as visible even when the visibility model would not have expected it; several
    detections of one track in one frame count once.
    """
    weights = view_weights(np.asarray(t, dtype=np.float64), params.view_time)
    n_frames = max(int(t.size), 1)
    conf = np.ones(hit_frame.shape) if hit_confidence is None else np.asarray(hit_confidence)
    keys = np.asarray(hit_track, dtype=np.int64) * n_frames + hit_frame
    order = np.lexsort((-conf, keys))
    hit_keys, first = np.unique(keys[order], return_index=True)
    best_conf = conf[order][first]
    seen_keys = np.union1d(hit_keys, np.asarray(visible_track) * n_frames + visible_frame)
    hit_w = weights[hit_keys % n_frames]
    h = np.bincount(hit_keys // n_frames, weights=hit_w, minlength=n_tracks)
    evidence = np.bincount(hit_keys // n_frames, weights=hit_w * best_conf, minlength=n_tracks)
    n = np.bincount(
        seen_keys // n_frames, weights=weights[seen_keys % n_frames], minlength=n_tracks
    )
    score = (h + 1.0) / (n + 2.0)
    return score, (score >= params.acceptance) & (evidence >= params.min_evidence - 1e-9)
