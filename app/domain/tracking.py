"""Within-session tracking: 3D detections of one session grouped into session objects.

Seed 003 (section IV-B, eq. 2): a detection is merged with an object of the same class
when its centroid lies inside the object's cuboid, or within the area of influence
``a_inf = α · ‖b_3D‖`` (the box diagonal times α = 0.9). Detections of one frame are
assigned one-to-one (Hungarian assignment on centroid distance), so two cups side by side
in one image stay two cups. The merged cuboid is the confidence-weighted mean of the
detections, which both reshapes it as the paper does and low-pass filters the centroid as
seed 000 eq. 4 does, independently of the frame rate.

Greedy frame-by-frame association leaves two kinds of fragments, which a second pass
joins (``merge_fragments``):

* label confusions: the detector names a chair "couch" in a few frames. Those detections
  carry the chair's box, at the chair's place, in frames where the chair itself was not
  reported (one object gives one detection per frame);
* split tracks: a first noisy detection starts a second object of the same label next to
  the real one.

A fragment is joined to a stronger track (more hits) when its centroid passes the merge
gate of that track, their boxes have similar extents, and the two were never detected in
the same frame. The last condition is what keeps two cups side by side apart: both are
seen in the same images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from app.domain.geometry import points_in_boxes
from app.domain.observations import Detections

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ALPHA = 0.9
UNASSIGNABLE = 1e9
FRAGMENT_SIZE_RATIO = 1.6


@dataclass(frozen=True)
class Tracks:
    """Session objects, one row per track, plus the track of every detection."""

    label: NDArray[np.str_]
    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    confidence: FloatArray
    hits: IntArray
    detection_track: IntArray

    def __len__(self) -> int:
        return int(self.label.shape[0])


def area_of_influence(size: FloatArray, alpha: float = ALPHA) -> FloatArray:
    """Seed 003 eq. 2: a_inf = α · ‖b_3D‖, the radius around a centroid (N,) in metres."""
    return alpha * np.linalg.norm(np.atleast_2d(size), axis=1)


def merge_gate(
    centers: FloatArray,
    track_center: FloatArray,
    track_size: FloatArray,
    track_yaw: FloatArray,
    alpha: float = ALPHA,
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Pairwise gate and distance between detections (D, 3) and tracks (T, 3).

    A pair may merge when the detection's centroid is inside the track's cuboid or within
    its area of influence. Returns (D, T) masks of the gate and the centroid distances.
    """
    n_det, n_trk = len(centers), len(track_center)
    dist = np.linalg.norm(centers[:, None, :] - track_center[None, :, :], axis=2)
    rows = np.repeat(np.arange(n_det), n_trk)
    cols = np.tile(np.arange(n_trk), n_det)
    inside = points_in_boxes(
        centers[rows], track_center[cols], track_size[cols], track_yaw[cols]
    ).reshape(n_det, n_trk)
    gate = inside | (dist <= area_of_influence(track_size, alpha)[None, :])
    return gate, dist


def assign(gate: NDArray[np.bool_], cost: FloatArray) -> tuple[IntArray, IntArray]:
    """One-to-one assignment minimising ``cost`` among gated pairs: (rows, cols)."""
    if gate.size == 0 or not gate.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, cols = linear_sum_assignment(np.where(gate, cost, UNASSIGNABLE))
    ok = gate[rows, cols]
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


class _TrackBuffer:
    """Growable columnar storage of running sums, one row per track."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self.label: list[str] = []
        self.weight = np.zeros(capacity)
        self.sum_center = np.zeros((capacity, 3))
        self.sum_size = np.zeros((capacity, 3))
        self.sum_yaw = np.zeros((capacity, 2))
        self.sum_conf = np.zeros(capacity)
        self.hits = np.zeros(capacity, dtype=np.int64)

    def add(self, label: str, center: FloatArray, size: FloatArray, yaw: float, c: float) -> int:
        i = self.n
        self.n += 1
        self.label.append(label)
        self.update(np.array([i]), center[None], size[None], np.array([yaw]), np.array([c]))
        return i

    def update(
        self, rows: IntArray, center: FloatArray, size: FloatArray, yaw: FloatArray, c: FloatArray
    ) -> None:
        w = np.maximum(c, 1e-3)
        self.weight[rows] += w
        self.sum_center[rows] += w[:, None] * center
        self.sum_size[rows] += w[:, None] * size
        self.sum_yaw[rows] += w[:, None] * np.stack([np.cos(2 * yaw), np.sin(2 * yaw)], axis=1)
        self.sum_conf[rows] += c
        self.hits[rows] += 1

    def absorb(self, into: int, row: int) -> None:
        """Add the running sums of track ``row`` to track ``into`` and empty ``row``."""
        self.weight[into] += self.weight[row]
        self.sum_center[into] += self.sum_center[row]
        self.sum_size[into] += self.sum_size[row]
        self.sum_yaw[into] += self.sum_yaw[row]
        self.sum_conf[into] += self.sum_conf[row]
        self.hits[into] += self.hits[row]
        self.weight[row] = 0.0
        self.hits[row] = 0

    def boxes(self, rows: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        w = np.maximum(self.weight[rows], 1e-12)[:, None]
        yaw = 0.5 * np.arctan2(self.sum_yaw[rows, 1], self.sum_yaw[rows, 0])
        return self.sum_center[rows] / w, self.sum_size[rows] / w, yaw


def _similar_extents(a: FloatArray, b: FloatArray, ratio: float) -> NDArray[np.bool_]:
    """Row-wise: all sorted box extents of a (K, 3) and b (K, 3) within a factor ``ratio``."""
    sa = np.sort(np.maximum(a, 1e-3), axis=1)
    sb = np.sort(np.maximum(b, 1e-3), axis=1)
    return np.all(np.abs(np.log(sa / sb)) <= np.log(ratio), axis=1)


def merge_fragments(
    buffer: _TrackBuffer,
    detection_track: IntArray,
    detection_frame: IntArray,
    alpha: float = ALPHA,
    size_ratio: float = FRAGMENT_SIZE_RATIO,
) -> IntArray:
    """Join fragments into stronger tracks (see the module docstring); new detection_track.

    Candidate pairs come from a k-d tree over the centroids, so the pass stays close to
    linear in the number of tracks; co-detection counts come from one sparse product.
    """
    n = buffer.n
    if n < 2:
        return detection_track
    rows_all = np.arange(n, dtype=np.int64)
    center, size, yaw = buffer.boxes(rows_all)
    hits = buffer.hits[:n].astype(np.float64)
    strength = hits + 1e-3 * buffer.sum_conf[:n]
    reach = area_of_influence(size, alpha)
    tree = cKDTree(center)
    pairs = tree.query_pairs(r=float(reach.max()) + 1e-9, output_type="ndarray")
    if pairs.size == 0:
        return detection_track
    weak = np.where(strength[pairs[:, 0]] < strength[pairs[:, 1]], pairs[:, 0], pairs[:, 1])
    strong = np.where(weak == pairs[:, 0], pairs[:, 1], pairs[:, 0])
    dist = np.linalg.norm(center[weak] - center[strong], axis=1)
    inside = points_in_boxes(center[weak], center[strong], size[strong], yaw[strong])
    ok = (inside | (dist <= reach[strong])) & _similar_extents(
        size[weak], size[strong], size_ratio
    )
    weak, strong, dist = weak[ok], strong[ok], dist[ok]
    if weak.size == 0:
        return detection_track
    has = detection_track >= 0
    n_frames = int(detection_frame.max()) + 1 if detection_frame.size else 1
    incidence = coo_matrix(
        (np.ones(int(has.sum())), (detection_track[has], detection_frame[has])),
        shape=(n, n_frames),
    ).tocsr()
    incidence.data[:] = 1.0
    together = np.asarray(
        incidence[weak].multiply(incidence[strong]).sum(axis=1), dtype=np.float64
    ).ravel()
    ok = together == 0
    weak, strong, dist = weak[ok], strong[ok], dist[ok]
    # strongest partners first, then nearest: each fragment joins one track
    parent = rows_all.copy()
    for k in np.lexsort((dist, -strength[strong])):
        w, t = int(weak[k]), int(strong[k])
        while parent[t] != t:
            t = int(parent[t])
        if parent[w] != w or t == w or buffer.hits[w] == 0:
            continue
        buffer.absorb(t, w)
        parent[w] = t
    root = parent.copy()
    while True:
        nxt = parent[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    out = detection_track.copy()
    out[has] = root[detection_track[has]]
    return out


def track(detections: Detections, alpha: float = ALPHA) -> Tracks:
    """Group a session's detections (in frame order) into session objects."""
    n = len(detections)
    buffer = _TrackBuffer(max(n, 1))
    detection_track = np.full(n, -1, dtype=np.int64)
    by_label: dict[str, list[int]] = {}
    order = np.argsort(detections.frame, kind="stable")
    frame_sorted = detections.frame[order]
    boundaries = np.flatnonzero(np.diff(frame_sorted)) + 1
    for group in np.split(order, boundaries):
        if group.size == 0:
            continue
        labels = detections.label[group]
        for label in np.unique(labels):
            dets = group[labels == label]
            known = np.asarray(by_label.get(str(label), []), dtype=np.int64)
            rows = cols = np.zeros(0, np.int64)
            if known.size:
                t_center, t_size, t_yaw = buffer.boxes(known)
                gate, dist = merge_gate(detections.center[dets], t_center, t_size, t_yaw, alpha)
                rows, cols = assign(gate, dist)
            if rows.size:
                matched = dets[rows]
                buffer.update(
                    known[cols],
                    detections.center[matched],
                    detections.size[matched],
                    detections.yaw[matched],
                    detections.confidence[matched],
                )
                detection_track[matched] = known[cols]
            fresh = np.setdiff1d(np.arange(dets.size), rows)
            for j in fresh:
                d = dets[j]
                i = buffer.add(
                    str(label),
                    detections.center[d],
                    detections.size[d],
                    float(detections.yaw[d]),
                    float(detections.confidence[d]),
                )
                by_label.setdefault(str(label), []).append(i)
                detection_track[d] = i
    detection_track = merge_fragments(buffer, detection_track, detections.frame, alpha)
    alive = np.flatnonzero(buffer.hits[: buffer.n] > 0)
    renumber = np.full(buffer.n, -1, dtype=np.int64)
    renumber[alive] = np.arange(alive.size)
    has = detection_track >= 0
    detection_track[has] = renumber[detection_track[has]]
    center, size, yaw = buffer.boxes(alive)
    hits = buffer.hits[alive].copy()
    labels = np.asarray(buffer.label, dtype=str)[alive] if alive.size else np.zeros(0, "U1")
    return Tracks(
        label=labels,
        center=center,
        size=size,
        yaw=yaw,
        confidence=buffer.sum_conf[alive] / np.maximum(hits, 1),
        hits=hits,
        detection_track=detection_track,
    )
