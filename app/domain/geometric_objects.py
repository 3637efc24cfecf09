"""Class-agnostic objects from geometry, in the object map (DESIGN.md step 9, issue 4).

A detector only knows its classes. The geometric step (``app.geometry``) compares the
session's reconstruction with the previous one (seed 004, "Robust and Efficient Object
Change Detection by Combining Global Semantic Information and Local Geometric
Verification", eq. 1 and section III-B) and gives verified clusters: ``new`` (in the session,
not before) and ``missing`` (before, not in the session, inside the space the session
observed), ``moves`` (a missing and a new cluster of the same shape, seed 001 "Object
Persistence in 3D for Home Robots", cases 2 and 3) and ``segments``, the compact things
standing on the session's supporting planes, each with its view descriptor. This module
puts them in the map, with the label ``unknown`` of the contract, after
``map_update.apply_session`` has applied the labelled detections:

* an ``unknown`` object is expected by geometry, not by the detector: the labelled update
  leaves it ``unknown`` (``map_update``), and here it is ``active`` when the session's
  surface points fill its box, ``inactive`` when a verified missing cluster lies on it,
  moved when that cluster's shape was found elsewhere, else ``unknown``;
* a new cluster whose shape matches the appearance model of an ``unknown`` object that
  is gone (this session or any earlier one) is that object, moved (seed 001 III-B: new
  views are matched against the stored views of the known objects, ``appearance``; its
  III-C case 2: "a previously unoccupied region now contains a known object");
* a new cluster that is a labelled object the session saw (on it, of its size) confirms
  it (its confidence is raised, seed 003 eq. 1 for a new one, and the cluster's box,
  point count and sample of points are kept as a ``confirmed`` sighting); elsewhere it is
  a new ``unknown`` object (a bottle put on a table is not the table);
* a missing cluster that is a labelled object the session missed confirms that miss
  (a ``confirmed_missing`` sighting, likewise);
* a segment where the map has nothing becomes a *latent* object: geometry that was there,
  not yet a change. It stays ``unknown`` and out of the object list and the diffs until a
  verified missing cluster lies on it (then it is ``missing``: "something here is gone")
  or its shape turns up elsewhere (``moved``). Latent objects are the ``unknown`` objects
  with no hit (``total_hits == 0``). A new cluster on a latent object of its size
  replaces it (the place's geometry is now the new object's). Latent geometry whose box
  the session observed (``box_coverage``: the space its depth rays crossed or ended in)
  without showing it gets an ``absent`` sighting; at ``latent_sessions`` of those since
  it was last shown it is retired silently (``present`` false), so that latent rows do
  not pile up. A patrol of another room, or one that saw the place hidden, does not age
  it.

Every object geometry saw, or looked for and did not see, gives a ``Sighting`` (its box,
a sample of the points of the new or missing cluster it was, and its view when it adds to
the object's model), which the caller stores with the session's results: the models are
a function of the session log. Probabilities follow seed 003 eqs. (1), (3)-(5) with the
cluster's confidence ``c``.

Robot-sent detections labelled ``unknown`` (the contract's word for what cannot be
attributed to a label) are objects of the same kind: expected by geometry only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.appearance import ABSENT, AppearanceModels, Sighting, match_to_models
from app.domain.geometry import ball_pairs, extents_similar, points_in_boxes
from app.domain.map_state import MapState, ObjectState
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


class SessionSurface(Protocol):
    """The session's reconstructed surface and the space it observed, in the map frame
    (``app.geometry``)."""

    @property
    def points(self) -> NDArray[np.float32]: ...

    def is_observed(self, xyz: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(M,) whether the session observed (free or occupied) each place (M, 3)."""
        ...


@dataclass(frozen=True)
class GeometricBoxes:
    """K clusters as gravity-aligned boxes: ``center``/``size`` (K, 3), ``yaw`` (K,);
    ``views`` (K, D) their view descriptors (NaN rows: none; None: not computed),
    ``points`` (K,) their point counts (None: not known) and ``samples`` K bounded
    samples (S, 3) of their points (``clustering.point_sample``; None: not kept)."""

    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    views: FloatArray | None = None
    points: IntArray | None = None
    samples: tuple[FloatArray, ...] | None = None

    def __len__(self) -> int:
        return int(self.center.shape[0])

    @classmethod
    def empty(cls) -> GeometricBoxes:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def view(self, k: int) -> FloatArray | None:
        """Cluster ``k``'s descriptor, or None when it has none."""
        if self.views is None or not len(self.views):
            return None
        row = np.asarray(self.views[k], np.float64)
        return row if bool(np.all(np.isfinite(row))) else None

    def count(self, k: int) -> int:
        return 0 if self.points is None else int(self.points[k])

    def sample(self, k: int) -> FloatArray | None:
        """Cluster ``k``'s sample of points, or None when none was kept."""
        return None if self.samples is None else self.samples[k]


@dataclass(frozen=True)
class GeometricEvidence:
    """What the geometric step found in one session (see the module docstring).

    ``moves`` (P, 2) pairs a row of ``missing`` with a row of ``new``; ``surface`` holds
    the session's points, for the test of whether an ``unknown`` object is still there,
    and the space it observed, for whether latent geometry it did not show was looked at.
    """

    new: GeometricBoxes
    missing: GeometricBoxes
    segments: GeometricBoxes
    moves: IntArray
    surface: SessionSurface


@dataclass(frozen=True)
class GeometryParams:
    """``confidence`` is the ``c`` of a verified cluster in seed 003 eqs. (1), (3);
    ``margin`` (m) grows boxes when deciding whether a cluster lies on an object;
    ``min_points`` is how many session points inside an object's box (above its bottom
    ``clearance``, m, so the table under it does not count) show it is still there;
    ``xi`` is the false-negative term of eqs. (3), (5) (``MapParams.xi``); a cluster
    confirms a labelled object when it lies on it with extents within ``size_ratio``;
    ``match_distance`` is the descriptor distance under which a new cluster is a gone
    object (``candidates.ChangeParams.match_distance``); latent geometry that
    ``latent_sessions`` sessions observed (at least ``latent_coverage`` of its box in the
    space they observed) without showing it since it was last shown is retired: a patrol
    that did not look at its place does not age it."""

    confidence: float = 0.8
    margin: float = 0.05
    min_points: int = 20
    clearance: float = 0.02
    xi: float = 0.05
    size_ratio: float = 2.0
    match_distance: float = 0.8
    latent_sessions: int = 5
    latent_coverage: float = 0.5


@dataclass(frozen=True)
class GeometryUpdate:
    """The map after the geometric step, and what it did (object numbers); ``sightings``
    are to be stored with the session (``appearance``)."""

    state: MapState
    new_unknown: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    latent_added: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    gone: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    moved: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    reidentified: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed_new: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed_missing: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    retired: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    unattributed_missing: int = 0
    sightings: tuple[Sighting, ...] = ()


def is_latent(state: MapState) -> BoolArray:
    """Rows that are latent geometry: ``unknown`` objects never seen as a change."""
    return np.asarray((state.label == UNKNOWN_LABEL) & (state.total_hits == 0), dtype=bool)


def is_listed(state: MapState) -> BoolArray:
    """Rows that are objects of the map's list and its movability: not latent geometry,
    and not merged into another object (``map_update`` step 7)."""
    return np.asarray(~is_latent(state) & (state.merged_into == 0), dtype=bool)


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
    """(N,) how many ``points`` lie in each box, above its bottom by ``clearance``: one
    k-d tree over the points, one ball query per box (its half diagonal), one vectorised
    box test over all the (box, point) pairs found."""
    out = np.zeros(len(center), np.int64)
    if len(points) == 0 or len(center) == 0:
        return out
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center, np.float64).reshape(-1, 3)
    size = np.asarray(size, np.float64).reshape(-1, 3)
    reach = 0.5 * np.linalg.norm(size, axis=1)
    box, point = ball_pairs(cKDTree(pts), center, reach)
    if not box.size:
        return out
    lifted = center + np.array([0.0, 0.0, 0.5 * clearance])
    shrunk = np.maximum(size - np.array([0.0, 0.0, clearance]), 1e-3)
    inside = points_in_boxes(pts[point], lifted[box], shrunk[box], np.asarray(yaw)[box])
    return np.bincount(box[inside], minlength=len(center)).astype(np.int64)


_GRID = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)],
                 np.float64) / 3.0
"""27 places spread through a unit box (offsets in sizes), for ``box_coverage``."""


def box_coverage(surface: SessionSurface, center: FloatArray, size: FloatArray,
                 yaw: FloatArray) -> FloatArray:
    """(N,) the share of each box's space the session observed: of 27 places spread
    through it (a 3 × 3 × 3 grid at a third of its size from the centre), those in the
    space its rays crossed or ended in (``SessionSurface.is_observed``, the test of
    differencing). A box behind a wall, or out of the patrol, is not covered."""
    center = np.asarray(center, np.float64).reshape(-1, 3)
    if not len(center):
        return np.zeros(0)
    local = _GRID[None, :, :] * np.asarray(size, np.float64).reshape(-1, 1, 3)
    turn = np.asarray(yaw, np.float64).reshape(-1, 1)
    c, s = np.cos(turn), np.sin(turn)
    places = np.stack([c * local[..., 0] - s * local[..., 1],
                       s * local[..., 0] + c * local[..., 1], local[..., 2]], axis=2)
    places += center[:, None, :]
    seen = np.asarray(surface.is_observed(places.reshape(-1, 3)), bool)
    out: FloatArray = seen.reshape(len(center), len(_GRID)).mean(axis=1)
    return out


def _added(
    boxes: GeometricBoxes, rows: IntArray, first: int, state: ObjectState, hits: int,
    confidence: float,
) -> MapState:
    """New ``unknown`` objects from the clusters ``rows`` of ``boxes``."""
    n = int(rows.size)
    c = np.full(n, confidence)
    return MapState.rows(
        n, first + n,
        number=first + np.arange(n, dtype=np.int64),
        label=np.full(n, UNKNOWN_LABEL),
        position=boxes.center[rows],
        size=boxes.size[rows],
        yaw=boxes.yaw[rows],
        probability=initial_probability(c),
        state=np.full(n, state, dtype=np.int8),
        present=np.ones(n, bool),
        hits=np.full(n, hits, np.int64),
        confidence=c,
        total_hits=np.full(n, hits, np.int64),
    )


class _Sightings:
    """The session's sightings, one per object: the kind, box and point sample of the
    latest cluster it was found as (a segment on it, ``seen``, adds only its view, unless
    the object was ``absent`` so far: then it was shown after all), and every view that
    adds to its model."""

    def __init__(self, models: AppearanceModels) -> None:
        self.models = models
        self.by_number: dict[int, Sighting] = {}

    def add(self, number: int, kind: str, boxes: GeometricBoxes, k: int) -> None:
        old = self.by_number.get(number)
        views = old.views if old is not None else ()
        view = boxes.view(k)
        if view is not None:
            # views are stored as float32 (app.db.sightings): the model this run grows must
            # be the one a replay rebuilds from them, to the bit
            view = view.astype(np.float32).astype(np.float64)
        if view is not None and self.models.novel(number, view, views):
            views = (*views, view)
        if old is not None and kind == "seen" and old.kind != ABSENT:
            self.by_number[number] = replace(old, views=views)
            return
        self.by_number[number] = Sighting(number, kind, np.array(boxes.center[k], float),
                                          np.array(boxes.size[k], float),
                                          float(boxes.yaw[k]), boxes.count(k), views,
                                          boxes.sample(k))

    def seen(self, number: int, state: MapState, row: int, kind: str = "seen") -> None:
        """Seen by the surface filling its box (or, ``absent``, its box observed and not
        filled): a sighting without a cluster of its own."""
        if number not in self.by_number:
            self.by_number[number] = Sighting(
                number, kind, np.array(state.position[row], float),
                np.array(state.size[row], float), float(state.yaw[row]))

    def all(self) -> tuple[Sighting, ...]:
        return tuple(self.by_number[n] for n in sorted(self.by_number))


def _nearest(rows: IntArray, position: FloatArray, to: FloatArray) -> int:
    return int(rows[np.argmin(np.linalg.norm(position[rows] - to, axis=1))])


def apply_geometry(
    before: MapState, after: MapState, evidence: GeometricEvidence,
    params: GeometryParams | None = None, models: AppearanceModels | None = None,
) -> GeometryUpdate:
    """The map ``after`` (``apply_session``'s) with the session's geometric evidence.

    ``before`` is the map before the session: objects numbered from its ``next_number``
    on were added by this session. ``models`` are the appearance models before the
    session (views, and the ``absent`` counts that age latent geometry). Pure and
    deterministic.
    """
    params = params or GeometryParams()
    models = models or AppearanceModels()
    ev = evidence
    s = after
    sightings = _Sightings(models)
    unknown = np.flatnonzero((s.label == UNKNOWN_LABEL) & s.present)
    labelled = np.flatnonzero((s.label != UNKNOWN_LABEL) & (s.merged_into == 0))

    probability = s.probability.copy()
    obj_state = s.state.copy()
    present = s.present.copy()
    position, size, yaw = s.position.copy(), s.size.copy(), s.yaw.copy()
    confidence = s.confidence.copy()
    hits, total_hits = s.hits.copy(), s.total_hits.copy()
    moved = s.moved.copy()
    departures = s.departures.copy()
    c = params.confidence

    def move(row: int, nj: int, kind: str) -> None:
        """Object ``row`` is new cluster ``nj``: it moved there (seed 003 eq. 3 with the
        distance's similarity, capped by its departures)."""
        target = ev.new.center[nj]
        sim = similarity(target[None], s.position[row][None])
        probability[row] = seen_again(probability[row:row + 1], np.array([c]), sim,
                                      params.xi)[0]
        position[row], size[row], yaw[row] = target, ev.new.size[nj], ev.new.yaw[nj]
        obj_state[row] = ObjectState.ACTIVE
        present[row] = True
        moved[row] = True
        departures[row] += 1
        probability[row] = min(probability[row],
                               float(departure_cap(departures[row:row + 1])[0]))
        hits[row] = 1
        total_hits[row] += 1
        confidence[row] = c
        sightings.add(int(s.number[row]), kind, ev.new, nj)

    # missing clusters on unknown objects: gone, or moved where their shape turned up
    on_unknown = lies_on(ev.missing.center, ev.missing.size, s.position[unknown],
                         s.size[unknown], s.yaw[unknown], params.margin)
    gone_rows: list[int] = []
    silent_rows: list[int] = []
    attributed: BoolArray = np.asarray(on_unknown.any(axis=1), dtype=bool)
    owner_of: dict[int, int] = {}
    for k in np.flatnonzero(attributed).tolist():
        # one missing thing: the nearest object it lies on is reported gone (a reported
        # object before latent geometry); latent fragments of the same thing go
        # silently, other reported objects are gone too
        rows = unknown[on_unknown[k]]
        reported = rows[s.total_hits[rows] > 0]
        nearest = _nearest(reported if reported.size else rows, s.position,
                           ev.missing.center[k])
        owner_of[k] = nearest
        gone_rows.append(nearest)
        for row in rows.tolist():
            if row != nearest:
                (silent_rows if s.total_hits[row] == 0 else gone_rows).append(row)
    gone_set = sorted(set(gone_rows))
    new_used = np.zeros(len(ev.new), bool)
    moved_rows: list[int] = []
    for mi, nj in np.asarray(ev.moves, dtype=np.int64).reshape(-1, 2).tolist():
        if mi not in owner_of or new_used[nj] or owner_of[mi] in moved_rows:
            continue
        new_used[nj] = True
        moved_rows.append(owner_of[mi])
        sightings.add(int(s.number[owner_of[mi]]), "moved", ev.missing, mi)
        move(owner_of[mi], nj, "moved")
    gone = np.array([r for r in gone_set if r not in moved_rows], dtype=np.int64)
    probability[gone] = not_seen(probability[gone], params.xi)
    obj_state[gone] = ObjectState.INACTIVE
    present[gone] = False
    # latent geometry reported gone is an object now (listed, in movability)
    total_hits[gone] = np.maximum(total_hits[gone], 1)
    reported_gone = set(gone.tolist())
    for k, row in owner_of.items():
        if row in reported_gone:
            sightings.add(int(s.number[row]), "gone", ev.missing, k)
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
    for row in there.tolist():
        sightings.seen(int(s.number[row]), s, row)
    # latent geometry the session looked at and did not show (neither its surface nor a
    # segment on it): absent once more; retired, silently, at ``latent_sessions`` such
    # sessions since it was last shown
    waiting = np.setdiff1d(rest, there)
    waiting = waiting[total_hits[waiting] == 0]
    waiting = waiting[~lies_on(ev.segments.center, ev.segments.size, s.position[waiting],
                               s.size[waiting], s.yaw[waiting], params.margin).any(axis=0)]
    looked = waiting[box_coverage(ev.surface, s.position[waiting], s.size[waiting],
                                  s.yaw[waiting]) >= params.latent_coverage]
    for row in looked.tolist():
        sightings.seen(int(s.number[row]), s, row, ABSENT)
    stale = np.array([r for r in looked.tolist()
                      if models.absent.get(int(s.number[r]), 0) + 1 >= params.latent_sessions],
                     np.int64)
    present[stale] = False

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
    for k, n in zip(*np.nonzero(on_seen), strict=True):
        sightings.add(int(s.number[seen_l[n]]), "confirmed", ev.new, int(k))
    for k, n in zip(*np.nonzero(on_missed), strict=True):
        sightings.add(int(s.number[missed_l[n]]), "confirmed_missing", ev.missing, int(k))
    unattributed = int(np.count_nonzero(~attributed & ~on_missed.any(axis=1)))

    # new clusters: an unknown object already there is that object (it was seen above);
    # a labelled one only when the cluster is that object (``_is``)
    reported_now = present & (s.label == UNKNOWN_LABEL) & (total_hits > 0)
    on_present = lies_on(ev.new.center, ev.new.size, position[reported_now],
                         size[reported_now], yaw[reported_now], params.margin).any(axis=1)
    on_present |= _is(ev.new, s, np.flatnonzero(present & (s.label != UNKNOWN_LABEL)),
                      params).any(axis=1)
    free = np.flatnonzero(~new_used & ~on_present & ~on_seen.any(axis=1))
    # ... the shape of a gone unknown object (this session's or an earlier one's): that
    # object, moved (seed 001 III-B, against all the stored views)
    gone_before = np.flatnonzero((s.label == UNKNOWN_LABEL) & ~present & (total_hits > 0))
    reidentified: list[int] = []
    if free.size and gone_before.size and ev.new.views is not None:
        pairs = match_to_models(models.with_sightings(sightings.all()),
                                ev.new.views[free], s.number[gone_before],
                                params.match_distance)
        for fi, gi in pairs:
            row = int(gone_before[gi])
            new_used[free[fi]] = True
            reidentified.append(row)
            move(row, int(free[fi]), "moved")
    new_rows = np.flatnonzero(~new_used & ~on_present & ~on_seen.any(axis=1))
    # a new cluster on latent geometry of its size replaces it: the place's geometry is
    # the new object's now (latent clutter it stands among stays; a missing cluster
    # prefers the reported object to latent geometry, so a later move has one owner)
    latent_now = np.flatnonzero(present & (s.label == UNKNOWN_LABEL) & (total_hits == 0))
    under = lies_on(ev.new.center[new_rows], ev.new.size[new_rows], position[latent_now],
                    size[latent_now], yaw[latent_now], params.margin)
    under &= extents_similar(ev.new.size[new_rows][:, None, :],
                             size[latent_now][None, :, :], params.size_ratio)
    replaced = latent_now[under.any(axis=0)]
    present[replaced] = False
    obj_state[replaced] = ObjectState.UNKNOWN
    updated = replace(
        s, probability=probability, state=obj_state, present=present, position=position,
        size=size, yaw=yaw, confidence=confidence, hits=hits, total_hits=total_hits,
        moved=moved, departures=departures,
    )
    fresh_objects = _added(ev.new, new_rows, s.next_number, ObjectState.ACTIVE, 1, c)
    for number, k in zip(fresh_objects.number.tolist(), new_rows.tolist(), strict=True):
        sightings.add(int(number), "new", ev.new, int(k))
    merged = updated.concat(fresh_objects)

    # segments where the map has nothing: latent geometry (on an unknown object already
    # there, it is a view of that object; being a labelled object: not a bottle on the
    # table, which is no table)
    unknown_now = np.flatnonzero(merged.present & (merged.label == UNKNOWN_LABEL))
    on_unknown_seg = lies_on(ev.segments.center, ev.segments.size,
                             merged.position[unknown_now], merged.size[unknown_now],
                             merged.yaw[unknown_now], params.margin)
    for k in np.flatnonzero(on_unknown_seg.any(axis=1)).tolist():
        row = _nearest(unknown_now[on_unknown_seg[k]], merged.position,
                       ev.segments.center[k])
        sightings.add(int(merged.number[row]), "seen", ev.segments, k)
    on_any = on_unknown_seg.any(axis=1)
    on_any |= _is(ev.segments, merged,
                  np.flatnonzero(merged.present & (merged.label != UNKNOWN_LABEL)),
                  params).any(axis=1)
    seg_rows = np.flatnonzero(~on_any)
    latent = _added(ev.segments, seg_rows, merged.next_number, ObjectState.UNKNOWN, 0, c)
    for number, k in zip(latent.number.tolist(), seg_rows.tolist(), strict=True):
        sightings.add(int(number), "latent", ev.segments, int(k))
    final = merged.concat(latent)
    moved_all = np.array(moved_rows + reidentified, dtype=np.int64)
    return GeometryUpdate(
        state=final,
        new_unknown=fresh_objects.number,
        latent_added=latent.number,
        gone=s.number[gone[~np.isin(gone, moved_all)]],
        moved=s.number[moved_all],
        reidentified=s.number[np.array(reidentified, dtype=np.int64)],
        confirmed_new=s.number[confirmed_new],
        confirmed_missing=s.number[confirmed_missing],
        retired=s.number[np.union1d(stale, replaced).astype(np.int64)],
        unattributed_missing=unattributed,
        sightings=sightings.all(),
    )
