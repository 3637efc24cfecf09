"""Class-agnostic objects from geometry, in the object map (DESIGN.md step 9, issue 4).

A detector only knows its classes. The geometric step (``app.geometry``) compares the
session's reconstruction with the previous one (seed 004, "Object-based change detection
using ...", eq. 1 and section III-B) and gives verified clusters: ``new`` (in the session,
not before) and ``missing`` (before, not in the session, inside the space the session
observed), ``moves`` (a missing and a new cluster of the same shape, seed 001 "Semantic
... re-identification", cases 2 and 3) and ``segments``, the compact things standing on
the session's supporting planes. This module puts them in the map, with the label
``unknown`` of the contract, after ``map_update.apply_session`` has applied the labelled
detections:

* an ``unknown`` object is expected by geometry, not by the detector: the labelled update
  leaves it ``unknown`` (``map_update``), and here it is ``active`` when the session's
  surface points fill its box, ``inactive`` when a verified missing cluster lies on it,
  moved when that cluster's shape was found elsewhere, else ``unknown``;
* a new cluster that is a labelled object the session saw (on it, of its size) confirms
  it (its confidence is raised, seed 003 eq. 1 for a new one); elsewhere it is a new
  ``unknown`` object (a bottle put on a table is not the table);
* a missing cluster that is a labelled object the session missed confirms that miss;
* a segment where the map has nothing becomes a *latent* object: geometry that was there,
  not yet a change. It stays ``unknown`` and out of the object list and the diffs until a
  verified missing cluster lies on it (then it is ``missing``: "something here is gone")
  or its shape turns up elsewhere (``moved``). Latent objects are the ``unknown`` objects
  with no hit (``total_hits == 0``).

Probabilities follow seed 003 eqs. (1), (3)-(5) with the cluster's confidence ``c``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from app.domain.geometry import extents_similar, points_in_boxes
from app.domain.map_state import MAX_OBSERVERS, MapState, ObjectState
from app.domain.probability import (
    departure_cap,
    initial_probability,
    not_seen,
    seen_again,
    similarity,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

UNKNOWN_LABEL = "unknown"


class SurfacePoints(Protocol):
    """The session's reconstructed surface, in the map frame (``app.geometry``)."""

    @property
    def points(self) -> NDArray[np.float32]: ...


@dataclass(frozen=True)
class GeometricBoxes:
    """K clusters as gravity-aligned boxes: ``center``/``size`` (K, 3), ``yaw`` (K,)."""

    center: FloatArray
    size: FloatArray
    yaw: FloatArray

    def __len__(self) -> int:
        return int(self.center.shape[0])

    @classmethod
    def empty(cls) -> GeometricBoxes:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


@dataclass(frozen=True)
class GeometricEvidence:
    """What the geometric step found in one session (see the module docstring).

    ``moves`` (P, 2) pairs a row of ``missing`` with a row of ``new``; ``surface`` holds
    the session's points, for the test of whether an ``unknown`` object is still there.
    """

    new: GeometricBoxes
    missing: GeometricBoxes
    segments: GeometricBoxes
    moves: IntArray
    surface: SurfacePoints


@dataclass(frozen=True)
class GeometryParams:
    """``confidence`` is the ``c`` of a verified cluster in seed 003 eqs. (1), (3);
    ``margin`` (m) grows boxes when deciding whether a cluster lies on an object;
    ``min_points`` is how many session points inside an object's box (above its bottom
    ``clearance``, m, so the table under it does not count) show it is still there;
    ``xi`` is the false-negative term of eqs. (3), (5) (``MapParams.xi``); a cluster
    confirms a labelled object when it lies on it with extents within ``size_ratio``."""

    confidence: float = 0.8
    margin: float = 0.05
    min_points: int = 20
    clearance: float = 0.02
    xi: float = 0.05
    size_ratio: float = 2.0


@dataclass(frozen=True)
class GeometryUpdate:
    """The map after the geometric step, and what it did (object numbers)."""

    state: MapState
    new_unknown: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    latent_added: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    gone: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    moved: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed_new: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed_missing: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    unattributed_missing: int = 0


def is_latent(state: MapState) -> BoolArray:
    """Rows that are latent geometry: ``unknown`` objects never seen as a change."""
    return np.asarray((state.label == UNKNOWN_LABEL) & (state.total_hits == 0), dtype=bool)


def lies_on(
    center: FloatArray, size: FloatArray, obj_center: FloatArray, obj_size: FloatArray,
    obj_yaw: FloatArray, margin: float,
) -> BoolArray:
    """(K, N): cluster k lies on object n — its centre inside the object's box grown by
    ``margin``, or the object's centre inside the cluster's (gravity-aligned) box grown
    by ``margin``."""
    k, n = len(center), len(obj_center)
    if k == 0 or n == 0:
        return np.zeros((k, n), bool)
    ck = np.repeat(center, n, axis=0)
    on = np.tile(obj_center, (k, 1))
    grown = np.tile(obj_size + 2 * margin, (k, 1))
    yaw = np.tile(obj_yaw, k)
    inside_obj = points_in_boxes(ck, on, grown, yaw)
    inside_cluster = np.all(
        np.abs(on - ck) <= 0.5 * np.repeat(size, n, axis=0) + margin, axis=1)
    return np.asarray((inside_obj | inside_cluster).reshape(k, n), dtype=bool)


def _is(clusters: GeometricBoxes, state: MapState, rows: IntArray,
        params: GeometryParams) -> BoolArray:
    """(K, len(rows)): cluster k is the labelled object ``rows[n]``: it lies on it and
    their boxes have similar extents (a bottle on a table lies on the table's box, but
    is not the table)."""
    on = lies_on(clusters.center, clusters.size, state.position[rows], state.size[rows],
                 state.yaw[rows], params.margin)
    similar = extents_similar(clusters.size[:, None, :], state.size[rows][None, :, :],
                              params.size_ratio)
    out: BoolArray = np.asarray(on & similar, dtype=bool)
    return out


def points_inside(
    points: NDArray[np.float32], center: FloatArray, size: FloatArray, yaw: FloatArray,
    clearance: float,
) -> IntArray:
    """(N,) how many ``points`` lie in each box, above its bottom by ``clearance``."""
    out = np.zeros(len(center), np.int64)
    if len(points) == 0:
        return out
    pts = np.asarray(points, dtype=np.float64)
    for i in range(len(center)):
        reach = 0.5 * float(np.linalg.norm(size[i]))
        near = pts[np.all(np.abs(pts - center[i]) <= reach, axis=1)]
        if not len(near):
            continue
        lifted = center[i] + np.array([0.0, 0.0, 0.5 * clearance])
        shrunk = size[i] - np.array([0.0, 0.0, clearance])
        m = len(near)
        out[i] = int(np.count_nonzero(points_in_boxes(
            near, np.tile(lifted, (m, 1)), np.tile(np.maximum(shrunk, 1e-3), (m, 1)),
            np.full(m, yaw[i]))))
    return out


def _added(
    boxes: GeometricBoxes, rows: IntArray, first: int, state: ObjectState, hits: int,
    confidence: float,
) -> MapState:
    """New ``unknown`` objects from the clusters ``rows`` of ``boxes``."""
    n = int(rows.size)
    c = np.full(n, confidence)
    return MapState(
        number=first + np.arange(n, dtype=np.int64),
        label=np.full(n, UNKNOWN_LABEL),
        position=boxes.center[rows],
        size=boxes.size[rows],
        yaw=boxes.yaw[rows],
        probability=initial_probability(c),
        state=np.full(n, state, dtype=np.int8),
        present=np.ones(n, bool),
        observers=np.full((n, MAX_OBSERVERS, 3), np.nan),
        expected=np.zeros(n, np.int64),
        hits=np.full(n, hits, np.int64),
        confidence=c,
        moved=np.zeros(n, bool),
        total_hits=np.full(n, hits, np.int64),
        departures=np.zeros(n, np.int64),
        next_number=first + n,
    )


def apply_geometry(
    before: MapState, after: MapState, evidence: GeometricEvidence,
    params: GeometryParams | None = None,
) -> GeometryUpdate:
    """The map ``after`` (``apply_session``'s) with the session's geometric evidence.

    ``before`` is the map before the session: objects numbered from its ``next_number``
    on were added by this session. Pure and deterministic.
    """
    params = params or GeometryParams()
    ev = evidence
    s = after
    unknown = np.flatnonzero((s.label == UNKNOWN_LABEL) & s.present)
    labelled = np.flatnonzero(s.label != UNKNOWN_LABEL)

    probability = s.probability.copy()
    obj_state = s.state.copy()
    present = s.present.copy()
    position, size, yaw = s.position.copy(), s.size.copy(), s.yaw.copy()
    confidence = s.confidence.copy()
    hits, total_hits = s.hits.copy(), s.total_hits.copy()
    moved = s.moved.copy()
    departures = s.departures.copy()
    c = params.confidence

    # missing clusters on unknown objects: gone, or moved where their shape turned up
    on_unknown = lies_on(ev.missing.center, ev.missing.size, s.position[unknown],
                         s.size[unknown], s.yaw[unknown], params.margin)
    gone_rows: list[int] = []
    silent_rows: list[int] = []
    attributed: BoolArray = np.asarray(on_unknown.any(axis=1), dtype=bool)
    for k in np.flatnonzero(attributed).tolist():
        # one missing thing: the nearest object it lies on is reported gone; latent
        # fragments of the same thing go silently, reported objects are gone too
        rows = unknown[on_unknown[k]]
        nearest = int(rows[np.argmin(np.linalg.norm(
            s.position[rows] - ev.missing.center[k], axis=1))])
        gone_rows.append(nearest)
        for row in rows.tolist():
            if row != nearest:
                (silent_rows if s.total_hits[row] == 0 else gone_rows).append(row)
    gone_set = sorted(set(gone_rows))
    new_used = np.zeros(len(ev.new), bool)
    moved_rows: list[int] = []
    for mi, nj in np.asarray(ev.moves, dtype=np.int64).reshape(-1, 2).tolist():
        owners = unknown[on_unknown[mi]] if attributed[mi] else np.zeros(0, np.int64)
        if owners.size != 1 or new_used[nj] or int(owners[0]) in moved_rows:
            continue
        row = int(owners[0])
        new_used[nj] = True
        moved_rows.append(row)
        target = ev.new.center[nj]
        sim = similarity(target[None], s.position[row][None])
        probability[row] = seen_again(probability[row:row + 1], np.array([c]), sim,
                                      params.xi)[0]
        position[row], size[row], yaw[row] = target, ev.new.size[nj], ev.new.yaw[nj]
        obj_state[row] = ObjectState.ACTIVE
        present[row] = True
        moved[row] = True
        departures[row] += 1
        probability[row] = min(probability[row], float(departure_cap(departures[row:row + 1])[0]))
        hits[row] = 1
        total_hits[row] += 1
        confidence[row] = c
    gone = np.array([r for r in gone_set if r not in moved_rows], dtype=np.int64)
    probability[gone] = not_seen(probability[gone], params.xi)
    obj_state[gone] = ObjectState.INACTIVE
    present[gone] = False
    # latent geometry reported gone is an object now (listed, in movability)
    total_hits[gone] = np.maximum(total_hits[gone], 1)
    silent = np.array(sorted(set(silent_rows) - set(gone_set) - set(moved_rows)), np.int64)
    present[silent] = False

    # the other unknown objects: still there when the session's surface fills their box
    rest = np.setdiff1d(unknown, np.concatenate([gone, silent, np.array(moved_rows, np.int64)]))
    inside = points_inside(ev.surface.points, s.position[rest], s.size[rest], s.yaw[rest],
                           params.clearance)
    there = rest[inside >= params.min_points]
    shown = there[total_hits[there] > 0]  # latent geometry stays silent while it stays
    probability[shown] = seen_again(probability[shown], np.full(shown.size, c),
                                    np.ones(shown.size), params.xi)
    obj_state[shown] = ObjectState.ACTIVE
    hits[shown] = 1
    total_hits[shown] += 1

    # labelled objects: a new cluster on one the session saw confirms it, a missing
    # cluster on one it missed confirms that
    seen_l = labelled[s.state[labelled] == ObjectState.ACTIVE]
    on_seen = _is(ev.new, s, seen_l, params)
    confirmed_new = np.unique(seen_l[on_seen.any(axis=0)])
    combined = 1.0 - (1.0 - confidence[confirmed_new]) * (1.0 - c)
    fresh = confirmed_new[s.number[confirmed_new] >= before.next_number]
    confidence[confirmed_new] = combined
    probability[fresh] = initial_probability(confidence[fresh])
    missed_l = labelled[s.state[labelled] == ObjectState.INACTIVE]
    on_missed = _is(ev.missing, s, missed_l, params)
    confirmed_missing = np.unique(missed_l[on_missed.any(axis=0)])
    unattributed = int(np.count_nonzero(~attributed & ~on_missed.any(axis=1)))

    # new clusters on no object: new unknown objects (latent geometry is no object: the
    # cluster is verified new geometry, whatever stood near it before)
    # an unknown object already there is that object (it was seen above); a labelled one
    # only when the cluster is that object (``_is``)
    shown_now = present & (s.label == UNKNOWN_LABEL) & (total_hits > 0)
    on_present = lies_on(ev.new.center, ev.new.size, position[shown_now], size[shown_now],
                         yaw[shown_now], params.margin).any(axis=1)
    on_present |= _is(ev.new, s, np.flatnonzero(present & (s.label != UNKNOWN_LABEL)),
                      params).any(axis=1)
    new_rows = np.flatnonzero(~new_used & ~on_present & ~on_seen.any(axis=1))
    updated = replace(
        s, probability=probability, state=obj_state, present=present, position=position,
        size=size, yaw=yaw, confidence=confidence, hits=hits, total_hits=total_hits,
        moved=moved, departures=departures,
    )
    fresh_objects = _added(ev.new, new_rows, s.next_number, ObjectState.ACTIVE, 1, c)
    merged = updated.concat(fresh_objects)

    # segments where the map has nothing: latent geometry
    # (on an unknown object already there, or being a labelled object: not a bottle on
    # the table, which is no table)
    unknown_now = merged.present & (merged.label == UNKNOWN_LABEL)
    on_any = lies_on(ev.segments.center, ev.segments.size, merged.position[unknown_now],
                     merged.size[unknown_now], merged.yaw[unknown_now],
                     params.margin).any(axis=1)
    on_any |= _is(ev.segments, merged,
                  np.flatnonzero(merged.present & (merged.label != UNKNOWN_LABEL)),
                  params).any(axis=1)
    seg_rows = np.flatnonzero(~on_any)
    latent = _added(ev.segments, seg_rows, merged.next_number, ObjectState.UNKNOWN, 0, c)
    final = merged.concat(latent)
    return GeometryUpdate(
        state=final,
        new_unknown=fresh_objects.number,
        latent_added=latent.number,
        gone=s.number[gone],
        moved=s.number[np.array(moved_rows, dtype=np.int64)],
        confirmed_new=s.number[confirmed_new],
        confirmed_missing=s.number[confirmed_missing],
        unattributed_missing=unattributed,
    )
