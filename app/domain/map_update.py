"""Apply one session to a site's map (DESIGN.md steps 4-8, seed 003 section V).

1. Track the session's detections into session objects (``tracking``).
2. Accept session objects by permanence (``permanence``).
3. Find the expected map objects: those whose place the session observed (``visibility``).
4. Match session objects to map objects of the same label (inside the box or within the
   area of influence, seed 003 eq. 2; one-to-one). Any track may confirm a known object;
   only accepted tracks may create or move one.
5. Re-identify moves (seed 001, cases 2 and 3): an expected object that was not seen and an
   unmatched accepted session object of the same label and similar size are one object that
   moved. A label held by a single object may also move from a place that was not observed.
6. Update probabilities and states (seed 003 eqs. 1, 3-5) and add new objects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from app.domain.map_state import MAX_OBSERVERS, MapState, ObjectState, merge_observers
from app.domain.observations import SessionObservations
from app.domain.permanence import PermanenceParams, permanence
from app.domain.probability import initial_probability, not_seen, seen_again, similarity
from app.domain.tracking import ALPHA, Tracks, assign, merge_gate, track
from app.domain.visibility import Occluders, VisibilityParams, observe

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class MapParams:
    """Parameters of the map update; defaults follow the papers where they give one."""

    alpha: float = ALPHA
    xi: float = 0.0
    match_slack: float = 0.1
    min_expected_frames: int = 2
    max_size_ratio: float = 2.0
    relocate_radius: float = 0.5
    permanence: PermanenceParams = field(default_factory=PermanenceParams)
    visibility: VisibilityParams = field(default_factory=VisibilityParams)


@dataclass(frozen=True)
class SessionUpdate:
    """The map after the session, and how the session's detections relate to it.

    ``detection_object`` (N,) is the object number each detection was attributed to, or
    0 for detections of rejected session objects (the pose-object edges of the graph).
    """

    state: MapState
    tracks: Tracks
    accepted: BoolArray
    track_object: IntArray
    detection_object: IntArray


def _size_similar(a: FloatArray, b: FloatArray, ratio: float) -> BoolArray:
    """Pairwise (A, B): all sorted box extents within a factor ``ratio`` of each other."""
    sa = np.sort(np.maximum(a, 1e-3), axis=1)[:, None, :]
    sb = np.sort(np.maximum(b, 1e-3), axis=1)[None, :, :]
    return np.all(np.abs(np.log(sa / sb)) <= np.log(ratio), axis=2)


def _match_by_label(
    labels_a: NDArray[np.str_],
    labels_b: NDArray[np.str_],
    gate_cost: Callable[[IntArray, IntArray], tuple[BoolArray, FloatArray]],
) -> tuple[IntArray, IntArray]:
    """One-to-one assignment within each label; ``gate_cost(ia, ib)`` gives (gate, cost)."""
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    for label in np.intersect1d(labels_a, labels_b):
        ia = np.flatnonzero(labels_a == label)
        ib = np.flatnonzero(labels_b == label)
        gate, cost = gate_cost(ia, ib)
        r, c = assign(gate, cost)
        rows.append(ia[r])
        cols.append(ib[c])
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(rows), np.concatenate(cols)


def _track_observers(tracks: Tracks, session: SessionObservations) -> FloatArray:
    """Observer sets of the session objects: the cameras that detected them."""
    det = session.detections
    has_track = tracks.detection_track >= 0
    empty = np.full((len(tracks), MAX_OBSERVERS, 3), np.nan)
    return merge_observers(
        empty, tracks.detection_track[has_track], session.frames.positions[det.frame[has_track]]
    )


def apply_session(state: MapState, session: SessionObservations, params: MapParams) -> SessionUpdate:
    """The map after ``session``, given the map ``state`` before it. Pure and deterministic."""
    frames, det = session.frames, session.detections
    tracks = track(det, params.alpha)
    n_map, n_trk = len(state), len(tracks)
    track_owner = -np.arange(1, n_trk + 1, dtype=np.int64)

    occluders = Occluders.from_boxes(
        np.concatenate([state.number[state.present], track_owner]),
        np.concatenate([state.position[state.present], tracks.center]),
        np.concatenate([state.size[state.present], tracks.size]),
        np.concatenate([state.yaw[state.present], tracks.yaw]),
        params.visibility,
    )

    # 2. permanence of the session objects
    track_observers = _track_observers(tracks, session)
    track_view = observe(
        tracks.center, track_owner, track_observers, frames, session.cameras, occluders,
        params.visibility,
    )
    has_track = tracks.detection_track >= 0
    _, accepted = permanence(
        n_trk,
        det.frame[has_track],
        tracks.detection_track[has_track],
        track_view.frame,
        track_view.point,
        frames.t,
        params.permanence,
    ) if n_trk else (np.zeros(0), np.zeros(0, bool))

    # 3. expected map objects
    map_view = observe(
        state.position, state.number, state.observers, frames, session.cameras, occluders,
        params.visibility,
    )
    expected = map_view.counts(n_map)

    # 4. match session objects to map objects of the same label
    def place_gate(it: IntArray, im: IntArray) -> tuple[BoolArray, FloatArray]:
        gate, dist = merge_gate(
            tracks.center[it], state.position[im], state.size[im], state.yaw[im], params.alpha
        )
        slack = dist <= (
            params.alpha * np.linalg.norm(state.size[im], axis=1)[None, :] + params.match_slack
        )
        # a present object at its place beats a remembered absent one
        cost = dist + np.where(state.present[im], 0.0, 0.05)[None, :]
        return gate | slack, cost

    t_match, m_match = _match_by_label(tracks.label, state.label, place_gate)

    # 5. re-identify moved objects among what is left
    track_free = np.ones(n_trk, bool)
    track_free[t_match] = False
    map_free = np.ones(n_map, bool)
    map_free[m_match] = False
    missed = map_free & state.present & (expected >= params.min_expected_frames)
    labels_present, label_counts = np.unique(state.label[state.present], return_counts=True)
    single = np.isin(state.label, labels_present[label_counts == 1])
    movable = map_free & state.present & (missed | single)
    cand_t = np.flatnonzero(track_free & accepted)
    cand_m = np.flatnonzero(movable)

    def move_gate(it: IntArray, im: IntArray) -> tuple[BoolArray, FloatArray]:
        ti, mi = cand_t[it], cand_m[im]
        gate = _size_similar(tracks.size[ti], state.size[mi], params.max_size_ratio)
        dist = np.linalg.norm(tracks.center[ti][:, None] - state.position[mi][None], axis=2)
        # prefer objects whose absence was observed over ones merely not looked at
        cost = dist + np.where(missed[mi], 0.0, 100.0)[None, :]
        return gate, cost

    r, c = _match_by_label(tracks.label[cand_t], state.label[cand_m], move_gate)
    t_move, m_move = cand_t[r], cand_m[c]

    # 6. probabilities, states, places
    t_seen = np.concatenate([t_match, t_move])
    m_seen = np.concatenate([m_match, m_move])
    probability = state.probability.copy()
    obj_state = np.full(n_map, ObjectState.UNKNOWN, dtype=np.int8)
    present = state.present.copy()
    inactive = map_free & (expected >= params.min_expected_frames)
    inactive[m_move] = False
    probability[inactive] = not_seen(probability[inactive], params.xi)
    obj_state[inactive] = ObjectState.INACTIVE
    present[inactive] = False

    s = similarity(tracks.center[t_seen], state.position[m_seen])
    probability[m_seen] = seen_again(
        probability[m_seen], tracks.confidence[t_seen], s, params.xi
    )
    obj_state[m_seen] = ObjectState.ACTIVE
    present[m_seen] = True
    position = state.position.copy()
    size = state.size.copy()
    yaw = state.yaw.copy()
    position[m_seen] = tracks.center[t_seen]
    size[m_seen] = tracks.size[t_seen]
    yaw[m_seen] = tracks.yaw[t_seen]
    confidence = state.confidence.copy()
    confidence[m_seen] = tracks.confidence[t_seen]
    hits = np.zeros(n_map, np.int64)
    hits[m_seen] = tracks.hits[t_seen]
    moved = np.zeros(n_map, bool)
    moved[m_move] = True

    relocated = m_seen[np.linalg.norm(
        tracks.center[t_seen] - state.position[m_seen], axis=1
    ) > params.relocate_radius]
    observers = state.observers.copy()
    observers[relocated] = np.nan

    # new objects: accepted session objects that matched nothing
    t_new = np.flatnonzero(track_free & accepted)
    t_new = np.setdiff1d(t_new, t_move)
    numbers_new = state.next_number + np.arange(t_new.size, dtype=np.int64)

    track_object = np.zeros(n_trk, np.int64)
    track_object[t_seen] = state.number[m_seen]
    track_object[t_new] = numbers_new

    updated = MapState(
        number=state.number,
        label=state.label,
        position=position,
        size=size,
        yaw=yaw,
        probability=probability,
        state=obj_state,
        present=present,
        observers=observers,
        expected=expected,
        hits=hits,
        confidence=confidence,
        moved=moved,
        next_number=state.next_number,
    )
    added = MapState(
        number=numbers_new,
        label=tracks.label[t_new].astype(str),
        position=tracks.center[t_new],
        size=tracks.size[t_new],
        yaw=tracks.yaw[t_new],
        probability=initial_probability(tracks.confidence[t_new]),
        state=np.full(t_new.size, ObjectState.ACTIVE, dtype=np.int8),
        present=np.ones(t_new.size, bool),
        observers=np.full((t_new.size, MAX_OBSERVERS, 3), np.nan),
        expected=np.zeros(t_new.size, np.int64),
        hits=tracks.hits[t_new],
        confidence=tracks.confidence[t_new],
        moved=np.zeros(t_new.size, bool),
        next_number=state.next_number + int(t_new.size),
    )
    new_state = updated.concat(added)

    detection_object = np.zeros(len(det), np.int64)
    detection_object[has_track] = track_object[tracks.detection_track[has_track]]
    attributed = detection_object > 0
    # numbers are ascending: objects are only ever appended
    rows = np.searchsorted(new_state.number, detection_object[attributed]).astype(np.int64)
    new_state = replace(
        new_state,
        observers=merge_observers(
            new_state.observers, rows, frames.positions[det.frame[attributed]]
        ),
    )
    return SessionUpdate(new_state, tracks, accepted, track_object, detection_object)
