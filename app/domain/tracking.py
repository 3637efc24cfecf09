"""Within-session tracking: 3D detections of one session grouped into session objects.

Seed 003 (section IV-B, eq. 2): a detection is merged with an object of the same class
when its centroid lies inside the object's cuboid, or within the area of influence
``a_inf = α · ‖b_3D‖`` (the box diagonal times α = 0.9), which we cap at 0.3 m
(``influence_radius``: with the full diagonal a chair's sphere would swallow the chair
next to it). Detections of one frame are assigned one-to-one (Hungarian assignment on
centroid distance), so two cups side by side in one image stay two cups. The merged
cuboid is the confidence-weighted mean of the detections, which both reshapes it as the
paper does and low-pass filters the centroid as seed 000 eq. 4 does, independently of
the frame rate. The tracks within reach of a frame's detections come from a k-d tree, so
a frame costs O(D log T), not O(D · T).

Greedy frame-by-frame association leaves two kinds of fragments, which a second pass
joins (``merge_fragments``):

* label confusions: the detector names a chair "couch" in a few frames. Those detections
  carry the chair's box, at the chair's place, in frames where the chair itself was not
  reported (one object gives one detection per frame);
* split tracks: a first noisy detection starts a second object of the same label next to
  the real one.

A detection of a weaker track (fewer hits) moves to a stronger track when it passes the
merge gate of that track, their boxes have similar extents, and the stronger track has no
detection in that frame. The last condition is what keeps two cups side by side apart:
both are seen in the same images.

Partial detections (``Detections.partial``: a lifted box cut by the image border, mostly
hidden, or of an implausible size; seed 003 III lifts a cuboid from whatever depth the
2D box holds) are tracked like the others, so they count as sightings, but their boxes
weigh ``PARTIAL_WEIGHT`` times less: a track's box is that of its whole detections, and
only a track with none (``Tracks.partial``) has the box of its partial ones, which the
map update uses to confirm an object, never to place one. In a session whose boxes were
lifted from depth, a track's centre is the weighted median of its detections' centres
(per axis), not their mean: a lifted box now and then lands on the table behind the
bowl or the wall behind the chair, and the mean went with it; mapped there in the first
session, the object was 0.3-0.5 m from where later sessions saw it, outside their
gates, and called missing (every session of the demo home rendered: false ``missing``
7 → 4 on seed 1, change F1 0.711 → 0.720 on seed 2; box3d sessions keep the mean).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from app.domain.geometry import extents_similar, points_in_boxes
from app.domain.observations import Detections

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

ALPHA = 0.9
MAX_INFLUENCE = 0.3
UNASSIGNABLE = 1e9
FRAGMENT_SIZE_RATIO = 1.6
PARTIAL_WEIGHT = 1e-3


@dataclass(frozen=True)
class Tracks:
    """Session objects, one row per track, plus the track of every detection.

    ``partial`` (T,) marks the tracks made of partial detections only: their box is not
    a measurement of the object (see the module docstring).
    """

    label: NDArray[np.str_]
    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    confidence: FloatArray
    hits: IntArray
    detection_track: IntArray
    partial: BoolArray

    def __len__(self) -> int:
        return int(self.label.shape[0])


def area_of_influence(size: FloatArray, alpha: float = ALPHA) -> FloatArray:
    """Seed 003 eq. 2: a_inf = α · ‖b_3D‖, the radius around a centroid (N,) in metres."""
    return np.asarray(alpha * np.linalg.norm(np.atleast_2d(size), axis=1), dtype=np.float64)


def influence_radius(
    size: FloatArray, alpha: float = ALPHA, cap: float = MAX_INFLUENCE
) -> FloatArray:
    """The merge radius we use: eq. 2's a_inf, capped at ``cap`` metres.

    Seed 003 Table I chooses α so that a_inf stays below the smallest distance between
    two objects of a class (0.62 m against 0.67 m for its chairs). With the full box
    diagonal, a chair (0.45 × 0.45 × 0.9 m) gets a_inf ≈ 1 m, while chairs around a table
    stand 0.5-0.6 m apart, so one sphere would swallow its neighbours. Larger objects are
    still merged generously through the "inside the cuboid" condition, which is what
    absorbs the spread of centroids seen from different sides.
    """
    return np.minimum(area_of_influence(size, alpha), cap)


def merge_gate(
    centers: FloatArray,
    track_center: FloatArray,
    track_size: FloatArray,
    track_yaw: FloatArray,
    alpha: float = ALPHA,
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Pairwise gate and distance between detections (D, 3) and tracks (T, 3).

    A pair may merge when the detection's centroid is inside the track's cuboid or within
    its area of influence (``influence_radius``). Returns (D, T) masks of the gate and the
    centroid distances.
    """
    n_det, n_trk = len(centers), len(track_center)
    dist = np.linalg.norm(centers[:, None, :] - track_center[None, :, :], axis=2)
    rows = np.repeat(np.arange(n_det), n_trk)
    cols = np.tile(np.arange(n_trk), n_det)
    inside = points_in_boxes(
        centers[rows], track_center[cols], track_size[cols], track_yaw[cols]
    ).reshape(n_det, n_trk)
    gate = inside | (dist <= influence_radius(track_size, alpha)[None, :])
    return gate, dist


def box_weights(confidence: FloatArray, partial: BoolArray) -> FloatArray:
    """Weights (N,) of detections in a track's mean box: the confidence (at least 1e-3),
    times ``PARTIAL_WEIGHT`` for a partial detection."""
    w: FloatArray = np.maximum(confidence, 1e-3) * np.where(partial, PARTIAL_WEIGHT, 1.0)
    return w


def assign(gate: NDArray[np.bool_], cost: FloatArray) -> tuple[IntArray, IntArray]:
    """One-to-one assignment minimising ``cost`` among gated pairs: (rows, cols)."""
    if gate.size == 0 or not gate.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, cols = linear_sum_assignment(np.where(gate, cost, UNASSIGNABLE))
    ok = gate[rows, cols]
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


def assign_by_label(
    labels_a: NDArray[np.str_],
    labels_b: NDArray[np.str_],
    gate_cost: Callable[[IntArray, IntArray], tuple[BoolArray, FloatArray]],
) -> tuple[IntArray, IntArray]:
    """One-to-one assignment within each label; ``gate_cost(ia, ib)`` gives (gate, cost).

    Labels are grouped with one sort each (no scan of the whole map per label), so the
    cost is O(N log N) plus the per-label assignments.
    """
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    if labels_a.size == 0 or labels_b.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order_a = np.argsort(labels_a, kind="stable")
    order_b = np.argsort(labels_b, kind="stable")
    sorted_a, sorted_b = labels_a[order_a], labels_b[order_b]
    common = np.intersect1d(sorted_a, sorted_b)
    start_a = np.searchsorted(sorted_a, common, side="left")
    end_a = np.searchsorted(sorted_a, common, side="right")
    start_b = np.searchsorted(sorted_b, common, side="left")
    end_b = np.searchsorted(sorted_b, common, side="right")
    for k in range(common.size):
        ia = order_a[start_a[k] : end_a[k]].astype(np.int64)
        ib = order_b[start_b[k] : end_b[k]].astype(np.int64)
        gate, cost = gate_cost(ia, ib)
        r, c = assign(gate, cost)
        rows.append(ia[r])
        cols.append(ib[c])
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(rows), np.concatenate(cols)


def assign_sparse(
    rows: IntArray, cols: IntArray, cost: FloatArray, n_rows: int, n_cols: int
) -> tuple[IntArray, IntArray]:
    """``assign`` over a sparse set of allowed pairs (rows[k], cols[k]) with ``cost[k]``.

    The pairs split into connected components (of a few rows and columns each in a map:
    an object is near few others); a component of one pair is matched directly and each
    larger one by its own dense assignment, so the cost follows the number of pairs, not
    n_rows × n_cols.
    """
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    graph = coo_matrix(
        (np.ones(rows.size), (rows, n_rows + cols)), shape=(n_rows + n_cols, n_rows + n_cols)
    )
    _, component = connected_components(graph, directed=False)
    edge_component = component[rows]
    count = np.bincount(edge_component, minlength=int(component.max()) + 1)
    lone = count[edge_component] == 1
    out_r = [rows[lone]]
    out_c = [cols[lone]]
    shared = np.flatnonzero(~lone)
    if shared.size:
        order = shared[np.argsort(edge_component[shared], kind="stable")]
        bounds = np.flatnonzero(np.diff(edge_component[order])) + 1
        for edges in np.split(order, bounds):
            r_ids, r_local = np.unique(rows[edges], return_inverse=True)
            c_ids, c_local = np.unique(cols[edges], return_inverse=True)
            dense = np.full((r_ids.size, c_ids.size), UNASSIGNABLE)
            allowed = np.zeros((r_ids.size, c_ids.size), bool)
            dense[r_local, c_local] = cost[edges]
            allowed[r_local, c_local] = True
            r, c = assign(allowed, dense)
            out_r.append(r_ids[r])
            out_c.append(c_ids[c])
    return np.concatenate(out_r).astype(np.int64), np.concatenate(out_c).astype(np.int64)


class _TrackBuffer:
    """Growable columnar storage of running sums, one row per track, plus the current
    mean boxes (kept up to date for the rows that change, so each frame costs O(D·T))."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        capacity = max(capacity, 1)
        self.label = np.zeros(capacity, dtype=np.int64)
        self.weight = np.zeros(capacity)
        self.sum_center = np.zeros((capacity, 3))
        self.sum_size = np.zeros((capacity, 3))
        self.sum_yaw = np.zeros((capacity, 2))
        self.center = np.zeros((capacity, 3))
        self.size = np.zeros((capacity, 3))
        self.yaw = np.zeros(capacity)
        self.reach = np.zeros(capacity)
        self.max_reach = 0.0

    def add(
        self, label: IntArray, center: FloatArray, size: FloatArray, yaw: FloatArray,
        w: FloatArray, alpha: float,
    ) -> IntArray:
        rows = np.arange(self.n, self.n + label.size, dtype=np.int64)
        self.n += int(label.size)
        self.label[rows] = label
        self.update(rows, center, size, yaw, w, alpha)
        return rows

    def update(
        self, rows: IntArray, center: FloatArray, size: FloatArray, yaw: FloatArray,
        w: FloatArray, alpha: float,
    ) -> None:
        """Add detections of weights ``w`` (``box_weights``) to the tracks ``rows``."""
        self.weight[rows] += w
        self.sum_center[rows] += w[:, None] * center
        self.sum_size[rows] += w[:, None] * size
        self.sum_yaw[rows] += w[:, None] * np.stack([np.cos(2 * yaw), np.sin(2 * yaw)], axis=1)
        weight = self.weight[rows][:, None]
        self.center[rows] = self.sum_center[rows] / weight
        self.size[rows] = self.sum_size[rows] / weight
        self.yaw[rows] = 0.5 * np.arctan2(self.sum_yaw[rows, 1], self.sum_yaw[rows, 0])
        # no detection farther than this can pass the merge gate of the track
        diagonal = np.sqrt(np.einsum("ij,ij->i", self.size[rows], self.size[rows]))
        reach = np.maximum(np.minimum(alpha * diagonal, MAX_INFLUENCE), 0.5 * diagonal)
        self.reach[rows] = reach
        self.max_reach = max(self.max_reach, float(reach.max()))


class _TrackIndex:
    """A k-d tree over the track centroids, rebuilt as tracks are added.

    Tracks added since the last rebuild are checked by brute force; the query radius
    is padded for the drift of a centroid since it was indexed.
    """

    PAD = 0.5
    BATCH = 128
    MAX_AGE = 200

    def __init__(self) -> None:
        self.tree: cKDTree | None = None
        self.size = 0
        self.age = 0

    def candidates(self, buffer: _TrackBuffer, centers: FloatArray) -> IntArray:
        """Tracks that may lie within reach of any of ``centers`` (sorted, unique)."""
        self.age += 1
        if buffer.n - self.size >= self.BATCH or (self.age > self.MAX_AGE and buffer.n):
            self.tree = cKDTree(buffer.center[: buffer.n])
            self.size = buffer.n
            self.age = 0
        recent = np.arange(self.size, buffer.n, dtype=np.int64)
        if self.tree is None or self.size == 0:
            return recent
        found = self.tree.query_ball_point(centers, r=buffer.max_reach + self.PAD)
        indexed = np.unique(np.concatenate([np.asarray(f, dtype=np.int64) for f in found]))
        return np.concatenate([indexed, recent])


def _summarise(
    detections: Detections, detection_track: IntArray, labels: NDArray[np.str_]
) -> Tracks:
    """Tracks from scratch: confidence-weighted mean boxes of their detections (centres:
    the weighted median when the boxes were lifted, see the module docstring)."""
    has = detection_track >= 0
    alive, inverse = np.unique(detection_track[has], return_inverse=True)
    n = alive.size
    c = detections.confidence[has]
    partial = detections.is_partial[has]
    w = box_weights(c, partial)
    weight = np.bincount(inverse, weights=w, minlength=n)

    def mean(values: FloatArray) -> FloatArray:
        cols = [np.bincount(inverse, weights=w * values[:, k], minlength=n) for k in range(3)]
        return np.stack(cols, axis=1) / np.maximum(weight, 1e-12)[:, None] if n else np.zeros(
            (0, 3)
        )

    def median(values: FloatArray) -> FloatArray:
        """Per track and axis, the weighted median of the detections' values."""
        out = np.zeros((n, 3))
        if not n:
            return out
        for k in range(3):
            order = np.lexsort((values[:, k], inverse))
            grp, val, wt = inverse[order], values[order, k], w[order]
            start = np.concatenate([[0.0], np.cumsum(weight)[:-1]])
            within = np.cumsum(wt) - start[grp]
            reached = within >= 0.5 * weight[grp] - 1e-12
            # the first row of each track's run that reaches half its weight
            rows = np.flatnonzero(reached)
            first = rows[np.concatenate([[True], grp[rows[1:]] != grp[rows[:-1]]])]
            out[grp[first], k] = val[first]
        return out

    yaw2 = 2.0 * detections.yaw[has]
    yaw = 0.5 * np.arctan2(
        np.bincount(inverse, weights=w * np.sin(yaw2), minlength=n),
        np.bincount(inverse, weights=w * np.cos(yaw2), minlength=n),
    )
    hits = np.bincount(inverse, minlength=n).astype(np.int64)
    out = np.full(detection_track.shape, -1, dtype=np.int64)
    out[has] = inverse
    return Tracks(
        label=labels[alive] if n else np.zeros(0, dtype="U1"),
        center=(median if detections.from_depth else mean)(
            detections.center[has]),
        size=mean(detections.size[has]),
        yaw=yaw,
        confidence=np.bincount(inverse, weights=c, minlength=n) / np.maximum(hits, 1),
        hits=hits,
        detection_track=out,
        partial=np.bincount(inverse[~partial], minlength=n) == 0,
    )


def merge_fragments(
    detections: Detections,
    tracks: Tracks,
    alpha: float = ALPHA,
    size_ratio: float = FRAGMENT_SIZE_RATIO,
) -> Tracks:
    """Move the detections of fragments into stronger tracks (see the module docstring).

    For a weaker track (fewer hits) next to a stronger one, each of its detections moves
    when it passes the stronger track's merge gate, its box has similar extents, and the
    stronger track has no detection in that frame. Detections that fail stay where they
    are, so a fragment that mixes two neighbours is split between them. Candidate pairs
    come from a k-d tree over the centroids; the work per pair is vectorised.
    """
    n = len(tracks)
    if n < 2:
        return tracks
    det_track = tracks.detection_track.copy()
    reach = influence_radius(tracks.size, alpha)
    box_reach = 0.5 * np.linalg.norm(tracks.size, axis=1)
    tree = cKDTree(tracks.center)
    pairs = tree.query_pairs(
        r=float(np.max(reach + box_reach)) + 1e-9, output_type="ndarray"
    )
    if pairs.size == 0:
        return tracks
    strength = tracks.hits + 1e-3 * tracks.confidence
    a, b = pairs[:, 0], pairs[:, 1]
    weak = np.where(strength[a] < strength[b], a, b)
    strong = np.where(weak == a, b, a)
    near = np.linalg.norm(tracks.center[weak] - tracks.center[strong], axis=1) <= (
        reach[strong] + box_reach[strong]
    )
    weak, strong = weak[near], strong[near]
    labels = np.asarray(tracks.label, dtype=str)
    n_frames = int(detections.frame.max()) + 1 if len(detections) else 1
    # (track, frame) keys of the current assignment, kept up to date as detections move
    occupied = set((det_track * n_frames + detections.frame)[det_track >= 0].tolist())
    moved_any = False
    for k in np.argsort(-strength[strong] * 1e6 + strength[weak], kind="stable"):
        w, t = int(weak[k]), int(strong[k])
        mine = np.flatnonzero(det_track == w)
        if mine.size == 0:
            continue
        centers = detections.center[mine]
        count = mine.size
        gate = points_in_boxes(
            centers,
            np.repeat(tracks.center[t : t + 1], count, axis=0),
            np.repeat(tracks.size[t : t + 1], count, axis=0),
            np.repeat(tracks.yaw[t : t + 1], count),
        ) | (np.linalg.norm(centers - tracks.center[t], axis=1) <= reach[t])
        gate &= extents_similar(
            detections.size[mine], np.repeat(tracks.size[t : t + 1], count, axis=0), size_ratio
        )
        frames = detections.frame[mine]
        free = np.array([(t * n_frames + int(f)) not in occupied for f in frames], dtype=bool)
        go = mine[gate & free]
        if go.size == 0:
            continue
        for d in go.tolist():
            occupied.discard(w * n_frames + int(detections.frame[d]))
            occupied.add(t * n_frames + int(detections.frame[d]))
        det_track[go] = t
        moved_any = True
    if not moved_any:
        return tracks
    return _summarise(detections, det_track, labels)


def seen_together(detection_track: IntArray, frame: IntArray, a: IntArray, b: IntArray
                  ) -> BoolArray:
    """(len(a),): whether session objects ``a[k]`` and ``b[k]`` have a detection in one
    frame (``detection_track`` and ``frame`` (N,): each detection's session object, -1 for
    none, and frame). The detector reports an object once per image, so two session
    objects seen together are two objects; -1 in ``a`` or ``b`` is never seen together."""
    tracked = detection_track >= 0
    out = np.zeros(len(a), bool)
    if not tracked.any() or not len(a):
        return out
    n_tracks = int(detection_track.max()) + 1
    n_frames = int(frame[tracked].max()) + 1
    seen = coo_matrix((np.ones(int(tracked.sum())), (detection_track[tracked],
                                                     frame[tracked])),
                      shape=(n_tracks, n_frames)).tocsr()
    seen.data[:] = 1.0  # a frame with two of its detections counts once
    ok = (a >= 0) & (b >= 0) & (a < n_tracks) & (b < n_tracks)
    both = seen[a[ok]].multiply(seen[b[ok]])
    out[ok] = np.asarray(both.sum(axis=1)).ravel() > 0
    return out


def size_spread(
    detections: Detections, tracks: Tracks, default: float = 0.1, floor: float = 0.02
) -> float:
    """Spread of one detection's box extents about its track's, in log units (≈ relative).

    Pooled over the tracks with at least three detections (whole ones: a partial box's
    extents measure a part of the object); ``default`` when the session
    has too few of them, and never below ``floor`` (boxes are never known better than
    that, even when a detector reports the same box every time). This is the noise of a
    single box, so the extents of a track of h detections are known to about spread / √h.
    """
    has = (tracks.detection_track >= 0) & ~detections.is_partial
    rows = tracks.detection_track[has]
    if rows.size == 0:
        return default
    many = tracks.hits[rows] >= 3
    if int(many.sum()) < 10:
        return default
    rows = rows[many]
    log_det = np.log(np.maximum(detections.size[has][many], 1e-3))
    # mean log extents per track, over the same detections
    n = len(tracks)
    counts = np.bincount(rows, minlength=n).astype(np.float64)
    mean = np.stack(
        [np.bincount(rows, weights=log_det[:, k], minlength=n) for k in range(3)], axis=1
    ) / np.maximum(counts, 1.0)[:, None]
    resid = log_det - mean[rows]
    dof = rows.size - int(np.count_nonzero(counts))
    if dof <= 0:
        return default
    return max(float(np.sqrt(np.sum(resid * resid) / (3.0 * dof))), floor)


def track(detections: Detections, alpha: float = ALPHA) -> Tracks:
    """Group a session's detections (in frame order) into session objects.

    Per frame, the detections are gated against the tracks within reach and assigned
    one-to-one (all labels in one assignment: pairs of different labels are not allowed,
    so the result is that of one assignment per label).
    """
    n = len(detections)
    buffer = _TrackBuffer(n)
    detection_track = np.full(n, -1, dtype=np.int64)
    names, codes = np.unique(np.asarray(detections.label, dtype=str), return_inverse=True)
    codes = codes.astype(np.int64)
    weights = box_weights(detections.confidence, detections.is_partial)
    order = np.argsort(detections.frame, kind="stable")
    boundaries = np.flatnonzero(np.diff(detections.frame[order])) + 1
    index = _TrackIndex()
    for group in np.split(order, boundaries):
        if group.size == 0:
            continue
        centers = detections.center[group]
        rows = cols = np.zeros(0, np.int64)
        candidates = index.candidates(buffer, centers)
        if candidates.size:
            near = np.linalg.norm(
                centers[:, None, :] - buffer.center[None, candidates], axis=2
            ) <= buffer.reach[None, candidates]
            near &= codes[group][:, None] == buffer.label[None, candidates]
            keep = near.any(axis=0)
            known = candidates[keep]
            if known.size:
                gate, dist = merge_gate(
                    centers, buffer.center[known], buffer.size[known], buffer.yaw[known], alpha
                )
                gate &= near[:, keep]
                r, c = assign(gate, dist)
                rows, cols = r, known[c]
        if rows.size:
            matched = group[rows]
            buffer.update(
                cols,
                detections.center[matched],
                detections.size[matched],
                detections.yaw[matched],
                weights[matched],
                alpha,
            )
            detection_track[matched] = cols
        fresh = np.ones(group.size, bool)
        fresh[rows] = False
        if fresh.any():
            d = group[fresh]
            detection_track[d] = buffer.add(
                codes[d],
                detections.center[d],
                detections.size[d],
                detections.yaw[d],
                weights[d],
                alpha,
            )
    labels = names[buffer.label[: buffer.n]] if buffer.n else np.zeros(0, dtype="U1")
    tracks = _summarise(detections, detection_track, labels)
    return merge_fragments(detections, tracks, alpha)
