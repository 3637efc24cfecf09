"""apply_session end to end on a small synthetic home: moves, removals, unobserved places."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.domain.diff import diff
from app.domain.map_state import MapState, ObjectState
from app.domain.map_update import MapParams, SessionUpdate, apply_session, observed_places
from app.domain.observations import Glimpses, SessionObservations
from app.domain.tracking import track

from .factories import FloatArray, WorldObject, loop_poses, patrol

ROOM = [(0.8, 0.6), (7.2, 0.6), (7.2, 3.4), (0.8, 3.4)]
CHAIR = (0.45, 0.45, 0.9)
WORLD: list[WorldObject] = [
    ("couch", (2.0, 1.5, 0.42), (1.9, 0.9, 0.85)),
    ("chair", (5.0, 2.5, 0.45), (0.45, 0.45, 0.9)),
    ("dining table", (4.0, 1.5, 0.38), (1.2, 0.8, 0.76)),
    ("cup", (4.2, 1.5, 0.8), (0.08, 0.08, 0.1)),
    ("book", (6.8, 2.0, 0.5), (0.15, 0.21, 0.03)),
    ("potted plant", (1.5, 3.0, 0.45), (0.4, 0.4, 0.9)),
]


def _observations(k: int, world: list[WorldObject]) -> SessionObservations:
    """Session k of a patrol around the room; odd sessions are misaligned by 1 degree."""
    return patrol(world, loop_poses(ROOM), yaw=np.radians(1.0) * (k % 2),
                  shift=(0.03 * k, -0.02 * k))


def _run(*sessions: list[WorldObject]) -> list[MapState]:
    state = MapState.empty()
    out = []
    for k, world in enumerate(sessions):
        state = apply_session(state, _observations(k, world), MapParams()).state
        out.append(state)
    return out


def test_a_static_home_maps_every_object_once_and_changes_nothing() -> None:
    first, second = _run(WORLD, WORLD)
    assert sorted(first.label.tolist()) == sorted(o[0] for o in WORLD)
    assert len(second) == len(first)
    np.testing.assert_array_equal(second.state, ObjectState.ACTIVE)
    out = diff(first, second)
    assert out.counts["new"] == out.counts["missing"] == out.counts["moved"] == 0
    # registration undid the misalignment: positions agree to a few millimetres
    np.testing.assert_allclose(second.position, first.position, atol=0.01)
    # seen twice, never moved: static (seed 003's static map is p > 0.5)
    assert np.all(second.probability > 0.5)


def test_moved_removed_and_new_objects() -> None:
    changed = [o for o in WORLD if o[0] != "book"]
    changed = [("cup", (6.5, 3.0, 0.5), o[2]) if o[0] == "cup" else o for o in changed]
    changed.append(("backpack", (3.0, 3.0, 0.23), (0.32, 0.2, 0.45)))
    first, second = _run(WORLD, changed)
    kinds = {(c.type, c.label) for c in diff(first, second).changes}
    assert kinds == {("moved", "cup"), ("missing", "book"), ("new", "backpack")}
    cup = int(np.flatnonzero(second.label == "cup")[0])
    assert second.moved[cup]
    assert second.departures[cup] == 1
    assert second.probability[cup] <= 0.5  # it left its place: not static any more
    book = int(np.flatnonzero(second.label == "book")[0])
    assert second.state[book] == ObjectState.INACTIVE
    # and the way back, with the first session's view of the backpack's place
    looked = observed_places(second, _observations(0, WORLD), MapParams())
    back = {(c.type, c.label) for c in diff(second, first, observed_in_to=looked).changes}
    assert back == {("moved", "cup"), ("new", "book"), ("missing", "backpack")}


def test_a_place_not_visited_is_unobserved_not_missing() -> None:
    poses_all = loop_poses(ROOM)
    # the robot stays in the left part of the room: the book, 4.5 m away, is out of range
    half = loop_poses(
        [(0.8, 0.6), (2.0, 0.6), (2.0, 3.4), (0.8, 3.4)], look_at_point=(1.0, 2.0, 0.5)
    )
    state = apply_session(MapState.empty(), patrol(WORLD, poses_all), MapParams()).state
    gone = [o for o in WORLD if o[0] != "book"]  # removed where the robot does not go
    after = apply_session(state, patrol(gone, half), MapParams()).state
    book = int(np.flatnonzero(after.label == "book")[0])
    assert after.state[book] == ObjectState.UNKNOWN
    types = {c.label: c.type for c in diff(state, after).changes}
    assert types.get("book") == "unobserved"
    assert "missing" not in types.values()


def test_tracks_come_back_in_the_map_frame() -> None:
    poses = loop_poses(ROOM)
    state = apply_session(MapState.empty(), patrol(WORLD, poses), MapParams()).state
    shifted = patrol(WORLD, poses, yaw=np.radians(1.5), shift=(0.08, -0.05))
    update = apply_session(state, shifted, MapParams())
    raw = track(shifted.detections)
    assert len(update.tracks) == len(raw)
    # the session's boxes were off by up to ~0.2 m; registered, they fall on the map's
    order = np.argsort(update.tracks.label)
    np.testing.assert_allclose(
        update.tracks.center[order], state.position[np.argsort(state.label)], atol=0.01
    )
    assert np.all(update.detection_object > 0)


RIGHT_PART = [(5.5, 0.6), (7.2, 0.6), (7.2, 3.4), (5.5, 3.4)]
"""A patrol of the right part of the room only: the potted plant is out of its range."""


def _run_poses(*sessions: tuple[list[WorldObject], list[FloatArray]]) -> list[MapState]:
    state = MapState.empty()
    out = []
    for k, (world, poses) in enumerate(sessions):
        observations = patrol(world, poses, yaw=np.radians(1.0) * (k % 2),
                              shift=(0.03 * k, -0.02 * k))
        state = apply_session(state, observations, MapParams()).state
        out.append(state)
    return out


def test_a_gone_object_is_re_identified_after_one_vain_look_but_not_after_two() -> None:
    """``max_absences``: the book missed once (by a patrol of part of the home) and found
    elsewhere is the book, moved; missed twice, it has left the home, and a book that
    turns up later is a new one."""
    without = [o for o in WORLD if o[0] != "book"]
    elsewhere = [*without, ("book", (3.0, 3.0, 0.5), (0.15, 0.21, 0.03))]
    whole, part = loop_poses(ROOM), loop_poses(RIGHT_PART, look_at_point=(6.5, 2.0, 0.5))

    once = _run_poses((WORLD, whole), (without, part), (elsewhere, whole))
    assert once[1].patrols.coverage[-1] < MapParams().full_patrol
    book = np.flatnonzero(once[2].label == "book")
    assert book.size == 1 and once[2].moved[book[0]]
    assert once[1].absences[book[0]] == 1 and once[2].absences[book[0]] == 0
    # it was not in the map between: new since then, moved since the first session
    assert [(c.type, c.label) for c in diff(once[1], once[2]).changes] == [("new", "book")]
    assert [(c.type, c.label) for c in diff(once[0], once[2]).changes] == [("moved", "book")]

    twice = _run(WORLD, without, without, elsewhere)
    books = np.flatnonzero(twice[3].label == "book")
    assert books.size == 2
    old, new = books
    assert twice[2].absences[old] == 2
    assert not twice[3].present[old] and twice[3].departures[old] == 0
    assert twice[3].present[new] and not twice[3].moved[new]
    assert [(c.type, c.label) for c in diff(twice[2], twice[3]).changes] == [("new", "book")]
    assert {(c.type, c.label) for c in diff(twice[0], twice[3]).changes} == {
        ("new", "book"), ("missing", "book")}


def test_an_object_a_whole_patrol_found_nowhere_has_left_and_one_like_it_is_new() -> None:
    """``patrols``: the patrol that found the book gone looked at the whole home, also at
    the place where a book turns up a session later, and found nothing there: the book
    had left, and that one is another book. After a patrol of part of the home (the
    test above) it is the book, moved: it may have been in the part not looked at."""
    without = [o for o in WORLD if o[0] != "book"]
    elsewhere = [*without, ("book", (3.0, 3.0, 0.5), (0.15, 0.21, 0.03))]
    states = _run(WORLD, without, elsewhere)
    assert states[1].patrols.coverage[-1] >= MapParams().full_patrol
    books = np.flatnonzero(states[2].label == "book")
    assert books.size == 2
    old, new = books
    assert not states[2].present[old] and states[2].departures[old] == 0
    assert states[2].present[new] and not states[2].moved[new]
    assert {(c.type, c.label) for c in diff(states[0], states[2]).changes} == {
        ("new", "book"), ("missing", "book")}
    assert [(c.type, c.label) for c in diff(states[1], states[2]).changes] == [("new", "book")]
    # the patrols kept are the last ``patrol_memory`` ones, with their frames when they
    # covered the whole home (the first found an empty map: nothing to cover)
    assert states[2].patrols.session.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(states[2].patrols.coverage, [0.0, 1.0, 1.0])
    assert np.bincount(states[2].patrols.patrol, minlength=3).tolist() == [
        0, *[len(loop_poses(ROOM))] * 2]


def test_a_place_seen_empty_before_the_object_went_is_no_evidence_that_it_left() -> None:
    """The whole patrol before the book went saw the place where it turns up empty (the
    book was still at its own place then); the patrol that found it gone covered part of
    the home only: the book found there next is the book, moved."""
    without = [o for o in WORLD if o[0] != "book"]
    elsewhere = [*without, ("book", (3.0, 3.0, 0.5), (0.15, 0.21, 0.03))]
    whole, part = loop_poses(ROOM), loop_poses(RIGHT_PART, look_at_point=(6.5, 2.0, 0.5))
    states = _run_poses((WORLD, whole), (WORLD, whole), (without, part), (elsewhere, whole))
    book = np.flatnonzero(states[3].label == "book")
    assert book.size == 1 and states[3].moved[book[0]]
    assert states[2].patrols.found_gone(states[2].number[book], np.array([2])).tolist() == [3]
    # the partial patrol is remembered without its frames
    assert np.bincount(states[3].patrols.patrol).tolist() == [len(whole), 0, len(whole)]


def test_a_replay_resumed_from_a_stored_snapshot_keeps_the_patrols() -> None:
    """The map after each session, dumped and loaded (as the worker resumes a replay),
    gives the next session the same map as the map kept in memory, patrols included."""
    from app.db import snapshots

    without = [o for o in WORLD if o[0] != "book"]
    elsewhere = [*without, ("book", (3.0, 3.0, 0.5), (0.15, 0.21, 0.03))]
    fresh = _run(WORLD, without, elsewhere)
    resumed = snapshots.load(*snapshots.dump(fresh[1]))
    again = apply_session(resumed, _observations(2, elsewhere), MapParams()).state
    for name in ("number", "label", "position", "size", "probability", "state", "present",
                 "departures", "absences", "since_seen"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh[2], name))
    for name in ("session", "coverage", "gone_number", "patrol", "camera2map", "seen_center"):
        np.testing.assert_array_equal(getattr(again.patrols, name),
                                      getattr(fresh[2].patrols, name))


def test_a_move_seen_at_its_new_place_first_is_found_when_the_old_place_is_seen_empty() -> None:
    """The patrol after the move sees only the book's new place: a new book (there are two
    books, so the one unseen is not the one that moved for sure). The next patrol sees its
    old place empty: the two are one book that moved (merged into the old one)."""
    left = loop_poses([(0.8, 0.6), (2.5, 0.6), (2.5, 3.4), (0.8, 3.4)],
                      look_at_point=(1.2, 2.0, 0.5))
    home = [*WORLD, ("book", (6.0, 3.2, 0.5), (0.15, 0.21, 0.03))]
    moved = [("book", (1.6, 1.2, 0.5), o[2]) if o[1] == (6.8, 2.0, 0.5) else o for o in home]
    first = apply_session(MapState.empty(), patrol(home, loop_poses(ROOM)), MapParams()).state
    second = apply_session(first, patrol(moved, left), MapParams()).state
    third = apply_session(second, patrol(moved, loop_poses(ROOM)), MapParams()).state

    old = int(np.flatnonzero((first.label == "book") & (first.position[:, 0] > 6.5))[0])
    books = np.flatnonzero(second.label == "book")
    assert books.size == 3 and second.present[books].all()  # mapped as new, old unseen
    young_row = int(books[-1])
    assert third.merged_into[young_row] == first.number[old]
    assert not third.present[young_row] and third.present[old] and third.moved[old]
    np.testing.assert_allclose(third.position[old], (1.6, 1.2, 0.5), atol=0.05)
    assert third.departures[old] == 1 and third.probability[old] <= 0.5

    def kinds(a: MapState, b: MapState) -> set[tuple[str, str]]:
        return {(c.type, c.label) for c in diff(a, b).changes}

    assert kinds(first, third) == {("moved", "book")}
    assert kinds(second, third) == set()  # the book was at its new place in both
    assert kinds(third, second) == set()
    assert ("new", "book") in kinds(first, second)  # what that patrol could tell


def _sighted_once(session: SessionObservations, label: str,
                  near: tuple[float, float, float] | None = None) -> SessionObservations:
    """``session`` with only the first detection of ``label`` (within 0.3 m of ``near``,
    when given) left: too weak to map."""
    det = session.detections
    chosen = det.label == label
    if near is not None:
        chosen &= np.linalg.norm(det.center - np.asarray(near), axis=1) < 0.3
    of_label = np.flatnonzero(chosen)
    keep = np.ones(len(det), bool)
    keep[of_label[1:]] = False
    kept = replace(det, **{name: getattr(det, name)[keep]
                           for name in ("frame", "label", "confidence", "center", "size",
                                        "yaw")})
    return replace(session, detections=kept)


def test_an_object_sighted_weakly_before_it_was_mapped_is_not_new() -> None:
    """One detection of the vase in the first patrol is too weak to map it; the second
    patrol sees it well. It was there in the first patrol, so the diff between them says
    nothing changed; the backpack, which the first patrol did not sight, is new."""
    home = [*WORLD, ("vase", (1.2, 1.0, 0.5), (0.15, 0.15, 0.3))]
    first = apply_session(MapState.empty(), _sighted_once(_observations(0, home), "vase"),
                          MapParams()).state
    assert "vase" not in first.label and first.sessions == 1 and len(first.weak) >= 1
    later = [*home, ("backpack", (3.0, 3.0, 0.23), (0.32, 0.2, 0.45))]
    second = apply_session(first, _observations(1, later), MapParams()).state
    vase = int(np.flatnonzero(second.label == "vase")[0])
    backpack = int(np.flatnonzero(second.label == "backpack")[0])
    assert second.first_seen[vase] == 1 and second.first_seen[backpack] == 2
    assert [(c.type, c.label) for c in diff(first, second).changes] == [("new", "backpack")]
    # backwards: the first patrol sighted the vase, so it is not missing there
    looked = observed_places(second, _observations(0, home), MapParams())
    assert {(c.type, c.label) for c in diff(second, first, observed_in_to=looked).changes} == {
        ("missing", "backpack")}
    # its first sighting is eq. 1 and this one eq. 3: more than a first sighting's p
    assert second.probability[vase] > second.probability[backpack]
    # the sighting that made an object is not remembered as a weak one any more
    assert not np.any(second.weak.label == "vase")


def test_a_weak_sighting_is_forgotten_after_weak_memory_sessions() -> None:
    """Sighted once, then its place not looked at for ``weak_memory`` sessions: mapped
    later, it is new."""
    params = MapParams(weak_memory=2)
    home = [*WORLD, ("vase", (6.6, 1.0, 0.5), (0.15, 0.15, 0.3))]
    left = loop_poses([(0.8, 0.6), (2.0, 0.6), (2.0, 3.4), (0.8, 3.4)],
                      look_at_point=(1.0, 2.0, 0.5))
    states = [apply_session(MapState.empty(), _sighted_once(_observations(0, home), "vase"),
                            params).state]
    for _ in (1, 2):  # two patrols that stay away from the vase
        states.append(apply_session(states[-1], patrol(home, left), params).state)
    # remembered in the next session, forgotten two sessions after it was made
    assert np.any(states[1].weak.label == "vase")
    assert not np.any(states[2].weak.label == "vase")
    states.append(apply_session(states[-1], _observations(3, home), params).state)
    vase = int(np.flatnonzero(states[3].label == "vase")[0])
    assert states[3].first_seen[vase] == 4
    assert ("new", "vase") in {(c.type, c.label) for c in diff(states[0], states[3]).changes}


def test_a_weak_sighting_ends_when_a_patrol_finds_its_place_empty() -> None:
    """Sighted once, then a patrol looks at the place and sees nothing: when a vase is
    mapped there later, it is new since that patrol (it was not there all along)."""
    home = [*WORLD, ("vase", (1.2, 1.0, 0.5), (0.15, 0.15, 0.3))]
    first = apply_session(MapState.empty(), _sighted_once(_observations(0, home), "vase"),
                          MapParams()).state
    assert np.any(first.weak.label == "vase")
    empty = apply_session(first, _observations(1, WORLD), MapParams()).state
    assert not np.any(empty.weak.label == "vase")
    back = apply_session(empty, _observations(2, home), MapParams()).state
    vase = int(np.flatnonzero(back.label == "vase")[0])
    assert back.first_seen[vase] == 3
    assert ("new", "vase") in {(c.type, c.label) for c in diff(empty, back).changes}
    assert ("new", "vase") in {(c.type, c.label) for c in diff(first, back).changes}


def test_lifted_boxes_noisier_than_box3d_get_a_wider_size_gate() -> None:
    """Two well-observed boxes 30 % apart in every extent: one object for boxes as noisy
    as lifted ones (spread 0.25), two for boxes as tight as a 3-D detector's (0.1)."""
    from app.domain.map_update import _size_chi2

    a = np.array([[0.45, 0.45, 0.9]])
    b = a * 1.3
    hits = np.array([20])
    params = MapParams()
    tight = _size_chi2(a, hits, b, hits, 0.1, params)[0, 0]
    lifted = _size_chi2(a, hits, b, hits, 0.25, params)[0, 0]
    assert tight > params.size_chi2_gate >= lifted
    # without the bias term the lifted pair would be refused as well
    no_bias = _size_chi2(a, hits, b, hits, 0.25, replace(params, size_bias=0.0))[0, 0]
    assert no_bias > params.size_chi2_gate


def test_a_lifted_detection_in_an_objects_grown_box_is_a_sighting_of_it() -> None:
    """``_lifted_sightings``: in a session of lifted boxes, a detection of the label within
    ``lifted_margin`` of a map object's box says it is there, whichever session object it
    went to; a 3-D detector's session, another label or a partial box say nothing."""
    from app.domain.map_update import _lifted_sightings
    from app.domain.observations import Detections

    state = MapState.rows(2, 3, number=np.array([1, 2]), label=np.array(["chair", "chair"]),
                          position=np.array([[1.0, 1.0, 0.45], [3.0, 1.0, 0.45]]),
                          size=np.array([[0.45, 0.45, 0.9]] * 2), present=np.ones(2, bool))

    def detections(label: str, x: float, partial: bool | None) -> Detections:
        return Detections(
            frame=np.array([0]), label=np.array([label]), confidence=np.array([0.8]),
            center=np.array([[x, 1.0, 0.45]]), size=np.array([[0.45, 0.45, 0.9]]),
            yaw=np.zeros(1), partial=None if partial is None else np.array([partial]))

    params = MapParams()

    def sighted(det: Detections, shows: list[int] | None = None) -> list[bool]:
        shown = None if shows is None else np.array(shows)
        return _lifted_sightings(state, det, shown, params).tolist()

    # 0.45 m from the first chair's centre: 0.225 + 0.3 reaches it
    assert sighted(detections("chair", 1.45, False)) == [True, False]
    assert not any(sighted(detections("chair", 1.6, False)))
    assert not any(sighted(detections("chair", 1.45, None)))
    assert not any(sighted(detections("couch", 1.45, False)))
    assert not any(sighted(detections("chair", 1.45, True)))
    # with 2D boxes: only when the detection's image shows that chair
    assert sighted(detections("chair", 1.45, False), [0]) == [True, False]
    assert not any(sighted(detections("chair", 1.45, False), [1]))  # the other chair's
    assert not any(sighted(detections("chair", 1.45, False), [-1]))  # nothing mapped
    # a detection without a 2D box (uploaded in 3D): the 3D rule decides
    from app.domain.image_agreement import NO_IMAGE

    assert sighted(detections("chair", 1.45, False), [NO_IMAGE]) == [True, False]


def test_a_detection_showing_an_object_inside_a_wide_box_sights_that_box_too() -> None:
    """``_lifted_sightings`` with 2D boxes: a box lifted across two chairs (mapped as one
    wide chair) cannot be told from the chair standing in it, from any viewpoint: a
    detection that shows the chair sights the wide box as well; the chair beside it
    that does not overlap it is not sighted."""
    from app.domain.map_update import _lifted_sightings
    from app.domain.observations import Detections

    state = MapState.rows(
        3, 4, number=np.array([1, 2, 3]), label=np.array(["chair"] * 3),
        position=np.array([[1.0, 1.0, 0.45], [1.3, 1.0, 0.45], [1.9, 1.0, 0.45]]),
        size=np.array([[0.45, 0.45, 0.9], [1.0, 0.5, 0.9], [0.45, 0.45, 0.9]]),
        present=np.ones(3, bool))
    det = Detections(frame=np.array([0]), label=np.array(["chair"]),
                     confidence=np.array([0.8]), center=np.array([[1.45, 1.0, 0.45]]),
                     size=np.array([[0.45, 0.45, 0.9]]), yaw=np.zeros(1),
                     partial=np.zeros(1, bool))
    # lifted within reach of all three, the detection shows the first chair
    assert _lifted_sightings(state, det, np.array([0]), MapParams()).tolist() == [
        True, True, False]


def test_a_lifted_piece_inside_a_mapped_object_of_its_label_is_no_new_object() -> None:
    """``_inside_a_mapped_one``: in a lifted session, a session object whose centre lies in
    the box (grown by half its largest extent, at most ``lifted_margin``) of a present map
    object of its label is a piece of it; a cup beside a cup, another label, an absent
    object or a 3-D detector's session are not."""
    from app.domain.map_update import _inside_a_mapped_one
    from app.domain.observations import Detections
    from app.domain.tracking import Tracks

    state = MapState.rows(2, 3, number=np.array([1, 2]), label=np.array(["tv", "cup"]),
                          position=np.array([[2.0, 4.8, 0.85], [1.0, 1.0, 0.8]]),
                          size=np.array([[1.2, 0.08, 0.7], [0.08, 0.08, 0.1]]))
    centers = np.array([[2.3, 4.7, 0.85], [1.0, 1.2, 0.8], [2.3, 4.7, 0.85]])
    tracks = Tracks(label=np.array(["tv", "cup", "couch"]), center=centers,
                    size=np.full((3, 3), 0.1), yaw=np.zeros(3), confidence=np.full(3, 0.8),
                    hits=np.full(3, 5), detection_track=np.zeros(0, np.int64),
                    partial=np.zeros(3, bool))
    lifted = Detections(frame=np.zeros(1, np.int64), label=np.array(["tv"]),
                        confidence=np.ones(1), center=np.zeros((1, 3)), size=np.ones((1, 3)),
                        yaw=np.zeros(1), partial=np.zeros(1, bool))
    rows = np.arange(3)
    present = np.ones(2, bool)
    assert _inside_a_mapped_one(state, present, tracks, rows, lifted, 0.3).tolist() == [
        True, False, False]  # the tv 10 cm in front of its thin box; the cup 0.2 m aside
    assert not _inside_a_mapped_one(state, ~present, tracks, rows, lifted, 0.3).any()
    box3d = replace(lifted, partial=None)
    assert not _inside_a_mapped_one(state, present, tracks, rows, box3d, 0.3).any()


def _lifted(session: SessionObservations) -> SessionObservations:
    """The same session as if its boxes had been lifted from depth (none partial)."""
    det = session.detections
    return replace(session, detections=replace(det, partial=np.zeros(len(det), bool)))


def _couch_x(*worlds: list[WorldObject], lifted: bool) -> list[float]:
    state, out = MapState.empty(), []
    for k, world in enumerate(worlds):
        session = _observations(k, world)
        state = apply_session(state, _lifted(session) if lifted else session,
                              MapParams()).state
        out.append(float(state.position[int(np.flatnonzero(state.label == "couch")[0]), 0]))
    return out


def test_a_lifted_session_averages_an_objects_place_a_box3d_one_takes_it() -> None:
    """``_lifted_place``: a lifted box moves with the viewpoint, so an object found at its
    place in a lifted session settles at the mean of its sightings (weighted by their
    detections); a 3-D detector's session places it where it was seen. Both are the
    same object, not a move."""
    nudged = [("couch", (2.2, 1.5, 0.42), o[2]) if o[0] == "couch" else o for o in WORLD]
    lifted = _couch_x(WORLD, nudged, lifted=True)
    box3d = _couch_x(WORLD, nudged, lifted=False)
    assert lifted[0] == box3d[0] == 2.0
    assert 2.05 < lifted[1] < 2.15  # half way: as many detections in either session
    assert abs(box3d[1] - 2.2) < 0.02


def test_lifted_extents_get_the_depths_slack_in_the_move_gate() -> None:
    """A phone 1 cm thick that turns up elsewhere lifted 3 cm thick, its boxes as noisy as
    lifted ones (0.2 in log extents): with ``lifted_slack`` added to both boxes the
    extents are within the size gates and the phone moved; the same boxes from a 3-D
    detector are a factor 3 apart in thickness: gone, and a new one."""
    phone = ("cell phone", (6.8, 2.0, 0.5), (0.07, 0.15, 0.01))
    thick = ("cell phone", (1.5, 2.5, 0.5), (0.07, 0.15, 0.03))
    home = [o for o in WORLD if o[0] != "book"]
    rng = np.random.default_rng(7)

    def noisy(k: int, world: list[WorldObject]) -> SessionObservations:
        session = _observations(k, world)
        det = session.detections
        size = det.size * np.exp(rng.normal(0.0, 0.2, det.size.shape))
        return replace(session, detections=replace(det, size=size))

    sessions = [noisy(0, [*home, phone]), noisy(1, [*home, thick])]

    def phone_changes(lift: bool, params: MapParams) -> set[str]:
        state = MapState.empty()
        states = []
        for session in sessions:
            state = apply_session(state, _lifted(session) if lift else session, params).state
            states.append(state)
        return {c.type for c in diff(*states).changes if c.label == "cell phone"}

    assert phone_changes(True, MapParams()) == {"moved"}
    assert phone_changes(False, MapParams()) == {"missing", "new"}
    assert phone_changes(True, MapParams(lifted_slack=0.0)) == {"missing", "new"}


def test_a_second_track_of_a_found_object_never_seen_beside_it_is_no_new_object() -> None:
    """``_second_track``: in a lifted session, a session object within ``lifted_margin`` of
    one that found a map object, of its label and never detected in the same frame, is
    that object seen from elsewhere; one detected in a frame with it is another object,
    as is one of another label; a 3-D detector's session says nothing."""
    from app.domain.map_update import _second_track
    from app.domain.observations import Detections
    from app.domain.tracking import Tracks

    labels = np.array(["cell phone", "cell phone", "cell phone", "cup"])
    centers = np.array([[2.0, 1.0, 0.8], [2.15, 1.0, 0.8], [1.85, 1.0, 0.8], [2.1, 1.1, 0.8]])
    # (track, frame) of each detection: the found phone in frames 0-2, the second one
    # in 3-4, the third also in frame 1, the cup in frame 3
    det_track = np.array([0, 0, 0, 1, 1, 2, 2, 3])
    frame = np.array([0, 1, 2, 3, 4, 1, 5, 3])
    tracks = Tracks(label=labels, center=centers, size=np.full((4, 3), 0.1),
                    yaw=np.zeros(4), confidence=np.full(4, 0.8),
                    hits=np.bincount(det_track).astype(np.int64), detection_track=det_track,
                    partial=np.zeros(4, bool))
    n = det_track.size
    lifted = Detections(frame=frame, label=labels[det_track], confidence=np.full(n, 0.8),
                        center=centers[det_track], size=np.full((n, 3), 0.1),
                        yaw=np.zeros(n), partial=np.zeros(n, bool))
    rows, found = np.array([1, 2, 3]), np.array([0])
    assert _second_track(tracks, lifted, rows, found, 0.3).tolist() == [0, -1, -1]
    assert _second_track(tracks, lifted, rows, found, 0.1).tolist() == [-1] * 3  # too far
    box3d = replace(lifted, partial=None)
    assert _second_track(tracks, box3d, rows, found, 0.3).tolist() == [-1] * 3


def _phone_seen_twice() -> tuple[MapState, SessionObservations, np.ndarray]:
    """The map of a lifted first session with a phone, and a lifted second session whose
    phone boxes jump 0.2 m half way through the patrol (the viewpoint changed), with the
    phone's detection rows."""
    home = [*WORLD, ("cell phone", (6.0, 1.2, 0.5), (0.07, 0.15, 0.01))]
    first = apply_session(MapState.empty(), _lifted(_observations(0, home)), MapParams()).state
    session = _lifted(_observations(1, home))
    det = session.detections
    phone = np.flatnonzero(det.label == "cell phone")
    later = phone[det.frame[phone] > np.median(det.frame[phone])]
    center = det.center.copy()
    center[later, 0] += 0.2
    return first, replace(session, detections=replace(det, center=center)), phone


def test_a_phone_tracked_twice_in_a_lifted_session_stays_one_phone(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """End to end: in a lifted session the phone's boxes jump 0.2 m half way through the
    patrol (the viewpoint changed), leaving two tracks; the second is the mapped phone
    seen from elsewhere: no new phone, and its detections are the phone's."""
    import app.domain.map_update as map_update

    first, session, phone = _phone_seen_twice()
    update = apply_session(first, session, MapParams())
    assert len(np.unique(update.tracks.detection_track[phone])) == 2
    number = int(first.number[np.flatnonzero(first.label == "cell phone")[0]])
    assert int((update.state.label == "cell phone").sum()) == 1
    assert set(update.detection_object[phone].tolist()) == {number}
    assert ("new", "cell phone") not in {(c.type, c.label)
                                         for c in diff(first, update.state).changes}
    # without the rule the second track is a new phone
    monkeypatch.setattr(map_update, "_second_track",
                        lambda tracks, det, rows, found, reach: np.full(rows.size, -1))
    plain = apply_session(first, session, MapParams())
    assert int((plain.state.label == "cell phone").sum()) == 2


def test_a_session_of_3d_boxes_with_a_few_lifted_ones_keeps_the_rules_of_3d_boxes() -> None:
    """``Detections.from_depth``: a session is one of lifted boxes when at least half of
    its boxes were lifted. The phone's two tracks of the lifted session above, with only
    the phone's rows lifted among uploaded 3D boxes: the second track is a new phone, as
    in a session of 3D boxes (``_second_track`` is for lifted boxes that move with the
    viewpoint); with half of the rows lifted, one phone."""
    first, session, phone = _phone_seen_twice()
    det = session.detections
    few = np.isin(np.arange(len(det)), phone)
    half = few | (np.arange(len(det)) % 2 == 0)
    assert replace(det, lifted=half).from_depth and not replace(det, lifted=few).from_depth
    assert not replace(det, partial=None).from_depth
    phones = []
    for lifted in (few, half):
        mixed = replace(session, detections=replace(det, lifted=lifted))
        state = apply_session(first, mixed, MapParams()).state
        phones.append(int((state.label == "cell phone").sum()))
    assert phones == [2, 1]


def _with_images(session: SessionObservations) -> SessionObservations:
    """``_lifted(session)`` with each detection's 2D box: the image of its own box."""
    from app.domain.image_agreement import project

    from .factories import CAMERA

    det = _lifted(session).detections
    n = len(det)
    bbox, _ = project(det.center, det.size, det.yaw, session.frames.camera2map[det.frame],
                      np.tile([CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy], (n, 1)),
                      np.tile([float(CAMERA.width), float(CAMERA.height)], (n, 1)))
    return replace(session, detections=replace(det, bbox=bbox))


def test_a_neighbours_detection_lifted_onto_a_gone_bowl_does_not_keep_it() -> None:
    """Two bowls 0.55 m apart on the table; the second leaves. One detection of the first
    is lifted 0.45 m off, 0.1 m from where the second stood (the depth at the image's
    edge was something in front of it). Its 2D box shows the first bowl, so it neither
    confirms nor sights the second, which is missing; without 2D boxes (3-D association
    alone) that stray box kept the gone bowl in the map."""
    bowl = (0.15, 0.15, 0.07)
    table = [o for o in WORLD if o[0] != "cup"]
    home = [*table, ("bowl", (3.8, 1.4, 0.8), bowl), ("bowl", (4.35, 1.4, 0.8), bowl)]
    after = [*table, ("bowl", (3.8, 1.4, 0.8), bowl)]

    def stray(session: SessionObservations) -> SessionObservations:
        det = session.detections
        first = int(np.flatnonzero(det.label == "bowl")[0])
        center = det.center.copy()
        center[first] = (4.3, 1.48, 0.82)
        return replace(session, detections=replace(det, center=center))

    def bowls_after(images: bool) -> tuple[MapState, MapState]:
        lift = _with_images if images else _lifted
        first = apply_session(MapState.empty(), lift(_observations(0, home)),
                              MapParams()).state
        second = apply_session(first, stray(lift(_observations(1, after))),
                               MapParams()).state
        return first, second

    first, second = bowls_after(images=True)
    assert int((first.label == "bowl").sum()) == 2
    gone = int(np.flatnonzero((first.label == "bowl") & (first.position[:, 0] > 4.0))[0])
    assert second.state[gone] == ObjectState.INACTIVE
    assert [(c.type, c.label) for c in diff(first, second).changes] == [("missing", "bowl")]
    first, second = bowls_after(images=False)
    assert second.state[gone] != ObjectState.INACTIVE
    assert ("missing", "bowl") not in {(c.type, c.label) for c in diff(first, second).changes}


def _couch_in_pieces(session: SessionObservations, offset: float) -> SessionObservations:
    """The couch's detections as pieces cut by the image border: alternately its left and
    right 0.9 m, ``offset`` metres along x from their place, partial."""
    det = session.detections
    couch = np.flatnonzero(det.label == "couch")
    center, size = det.center.copy(), det.size.copy()
    side = np.where(np.arange(couch.size) % 2 == 0, -0.5, 0.5)
    center[couch, 0] += side + offset
    size[couch, 0] = 0.9
    partial = np.zeros(len(det), bool)
    partial[couch] = True
    return replace(session, detections=replace(det, center=center, size=size,
                                               partial=partial))


def test_a_couch_seen_only_in_pieces_dates_from_that_session_once_it_is_mapped() -> None:
    """A first lifted patrol sees the couch only cut by the image border (partial pieces:
    they place nothing); the second sees it whole and maps it. The pieces were the couch,
    there then: it dates from the first patrol, and the diff between the two is empty.
    Pieces seen 2 m from where the couch is mapped were something else: it is new."""
    def couch_after(offset: float) -> tuple[MapState, MapState]:
        first = apply_session(MapState.empty(),
                              _couch_in_pieces(_lifted(_observations(0, WORLD)), offset),
                              MapParams()).state
        second = apply_session(first, _lifted(_observations(1, WORLD)), MapParams()).state
        return first, second

    first, second = couch_after(0.0)
    assert "couch" not in first.label and np.any(first.weak.label == "couch")
    couch = int(np.flatnonzero(second.label == "couch")[0])
    assert second.first_seen[couch] == 1
    assert list(diff(first, second).changes) == []
    first, second = couch_after(2.0)
    couch = int(np.flatnonzero(second.label == "couch")[0])
    assert second.first_seen[couch] == 2
    assert ("new", "couch") in {(c.type, c.label) for c in diff(first, second).changes}


def _half_lifted_off(session: SessionObservations, label: str, axis: int,
                     offset: float) -> SessionObservations:
    """``session`` with the later half of ``label``'s detections lifted ``offset`` metres
    off along map ``axis`` (their 2D boxes unchanged)."""
    det = session.detections
    rows = np.flatnonzero(det.label == label)
    center = det.center.copy()
    center[rows[rows.size // 2:], axis] += offset
    return replace(session, detections=replace(det, center=center))


def test_a_second_track_whose_images_show_a_found_object_is_that_object() -> None:
    """In a lifted session, half of the cup's detections are lifted 0.5 m off (beyond
    ``lifted_margin``: the depth at its small 2D box was of something in front), and
    tracked apart. Their 2D boxes are the cup's image, and the cup was found at its
    place: they are its sightings, not a new cup. Without the 2D boxes, a second cup."""
    home = [*WORLD[:3], *WORLD[4:], ("cup", (5.8, 1.5, 0.8), (0.08, 0.08, 0.1))]

    def cups_after(images: bool) -> tuple[MapState, SessionObservations, SessionUpdate]:
        lift = _with_images if images else _lifted
        first = apply_session(MapState.empty(), lift(_observations(0, home)),
                              MapParams()).state
        session = _half_lifted_off(lift(_observations(1, home)), "cup", 1, -0.5)
        return first, session, apply_session(first, session, MapParams())

    first, session, update = cups_after(images=True)
    cup = np.flatnonzero(session.detections.label == "cup")
    assert len(np.unique(update.tracks.detection_track[cup])) == 2
    number = int(first.number[np.flatnonzero(first.label == "cup")[0]])
    assert int((update.state.label == "cup").sum()) == 1
    assert set(update.detection_object[cup].tolist()) == {number}
    assert list(diff(first, update.state).changes) == []
    _, _, plain = cups_after(images=False)
    assert int((plain.state.label == "cup").sum()) == 2


def test_a_session_object_whose_images_show_another_object_is_no_move_of_a_gone_one(
) -> None:
    """The second chair leaves; in the same lifted session, half of the first chair's
    detections are lifted 0.6 m off and tracked apart. Their 2D boxes show the first
    chair: that session object is the first chair seen again, not the second chair
    moved there, which is missing. Without the 2D boxes the gone chair "moved"."""
    chair = (0.45, 0.45, 0.9)
    home = [*WORLD, ("chair", (6.3, 2.3, 0.45), chair)]

    def chair_changes(images: bool) -> set[tuple[str, str]]:
        lift = _with_images if images else _lifted
        first = apply_session(MapState.empty(), lift(_observations(0, home)),
                              MapParams()).state
        session = _half_lifted_off(lift(_observations(1, WORLD)), "chair", 0, 0.6)
        second = apply_session(first, session, MapParams()).state
        return {(c.type, c.label) for c in diff(first, second).changes}

    assert chair_changes(images=True) == {("missing", "chair")}
    assert ("moved", "chair") in chair_changes(images=False)


def test_lifted_extents_may_differ_by_the_lifted_size_ratio_in_the_move_gate() -> None:
    """A phone lifted 0.10 × 0.25 m in one session and 0.23 × 0.23 m where it turns up in
    the next (a small flat box lifted from depth is that far off), its boxes as noisy as
    lifted ones: within ``lifted_size_ratio`` (and the χ² gate) it moved; held to
    ``max_size_ratio`` as a 3-D detector's boxes are, it is gone and a new one (so for
    the noise of rng seeds 3, 7 and 11 alike)."""
    phone = ("cell phone", (6.8, 2.0, 0.5), (0.10, 0.25, 0.02))
    square = ("cell phone", (1.5, 2.5, 0.5), (0.23, 0.23, 0.02))
    home = [o for o in WORLD if o[0] != "book"]
    rng = np.random.default_rng(11)

    def noisy(k: int, world: list[WorldObject]) -> SessionObservations:
        session = _lifted(_observations(k, world))
        det = session.detections
        size = det.size * np.exp(rng.normal(0.0, 0.2, det.size.shape))
        return replace(session, detections=replace(det, size=size))

    sessions = [noisy(0, [*home, phone]), noisy(1, [*home, square])]

    def phone_changes(params: MapParams) -> set[str]:
        states = [apply_session(MapState.empty(), sessions[0], params).state]
        states.append(apply_session(states[0], sessions[1], params).state)
        return {c.type for c in diff(*states).changes if c.label == "cell phone"}

    assert phone_changes(MapParams()) == {"moved"}
    assert phone_changes(MapParams(lifted_size_ratio=1.6)) == {"missing", "new"}


@pytest.mark.parametrize("dx", [0.55, 0.6, 0.7])
def test_a_new_chair_beside_a_found_one_stays_new_though_its_images_overlap_it(
    dx: float,
) -> None:
    """A chair added 0.55-0.7 m beside the mapped one: its 2D boxes overlap the mapped
    chair's image from many viewpoints, but the two are detected in the same frames, so
    it is another chair, new; and the second chair of a home moved there moved."""
    chair = (0.45, 0.45, 0.9)
    beside = ("chair", (5.0 + dx, 2.5, 0.45), chair)
    first = apply_session(MapState.empty(), _with_images(_observations(0, WORLD)),
                          MapParams()).state
    second = apply_session(first, _with_images(_observations(1, [*WORLD, beside])),
                           MapParams()).state
    assert int((second.label == "chair").sum()) == 2
    assert [(c.type, c.label) for c in diff(first, second).changes] == [("new", "chair")]
    home = [*WORLD, ("chair", (6.3, 2.3, 0.45), chair)]
    first = apply_session(MapState.empty(), _with_images(_observations(0, home)),
                          MapParams()).state
    second = apply_session(first, _with_images(_observations(1, [*WORLD, beside])),
                           MapParams()).state
    assert [(c.type, c.label) for c in diff(first, second).changes] == [("moved", "chair")]


def _glimpsed(session: SessionObservations, label: str, kept: int,
              as_label: str | None = None) -> SessionObservations:
    """``session`` (with 2D boxes) with all but ``kept`` of ``label``'s detections turned
    into glimpses of confidence 0.6 (2D boxes the lifting left out), named ``as_label``."""
    det = session.detections
    assert det.bbox is not None
    rows = np.flatnonzero(det.label == label)
    keep = np.ones(len(det), bool)
    keep[rows[kept:]] = False
    out = rows[kept:]
    glimpses = Glimpses(frame=det.frame[out],
                        label=np.full(out.size, as_label or label, dtype=det.label.dtype),
                        confidence=np.full(out.size, 0.6), bbox=det.bbox[out])
    kept_det = replace(det, frame=det.frame[keep], label=det.label[keep],
                       confidence=det.confidence[keep], center=det.center[keep],
                       size=det.size[keep], yaw=det.yaw[keep], partial=det.is_partial[keep],
                       bbox=det.bbox[keep])
    return replace(session, detections=kept_det, glimpses=glimpses)


def test_glimpses_of_an_object_lifted_once_count_as_its_detections() -> None:
    """A cup whose detections but one fell below the lifting's confidence threshold:
    one lifted box is too little evidence for a new object, but the 2D boxes left out
    (glimpses) cover that box's image in their frames, and with them the cup is
    mapped; glimpses of another label, or none, leave it unmapped, as they do in a
    session of mostly uploaded 3D boxes (only the cup's box lifted)."""
    session = _with_images(_observations(0, WORLD))
    assert int((session.detections.label == "cup").sum()) >= 4

    def cups(glimpse_label: str | None, mixed: bool = False) -> int:
        glimpsed = _glimpsed(session, "cup", 1, glimpse_label)
        if glimpse_label is None:
            glimpsed = replace(glimpsed, glimpses=None)
        if mixed:
            det = glimpsed.detections
            glimpsed = replace(glimpsed, detections=replace(det, lifted=det.label == "cup"))
        state = apply_session(MapState.empty(), glimpsed, MapParams()).state
        return int((state.label == "cup").sum())

    assert cups("cup") == 1
    assert cups(None) == 0
    assert cups("bowl") == 0
    assert cups("cup", mixed=True) == 0


def _cut(session: SessionObservations, label: str, stray: float = 0.0) -> SessionObservations:
    """``session`` lifted, with ``label``'s detections partial: the 2D boxes are the
    images of the whole objects, clipped to the frame, as a detector's are, but the lifted
    boxes measure the two thirds in view (the far third along the object's x cut off by
    the border, so their centres lie a sixth of its length off the object's), then moved
    ``stray`` metres along map x (off their images)."""
    whole = _with_images(session)
    det = whole.detections
    rows = det.label == label
    size, center = det.size.copy(), det.center.copy()
    along = np.stack([np.cos(det.yaw), np.sin(det.yaw)], axis=1)
    center[rows, :2] -= along[rows] * size[rows, :1] / 6.0
    size[rows, 0] *= 2 / 3
    center[rows, 0] += stray
    return replace(whole, detections=replace(det, partial=det.is_partial | rows, size=size,
                                             center=center))


def _chair_mapped() -> tuple[list[WorldObject], MapState]:
    """``WORLD`` without its chair, and the map of a lifted first session with the chair
    (0.45 x 0.45 x 0.9 m) at (5.0, 2.5)."""
    home = [o for o in WORLD if o[0] != "chair"]
    first = apply_session(MapState.empty(),
                          _with_images(_observations(0, [*home, ("chair", (5.0, 2.5, 0.45),
                                                                  CHAIR)])),
                          MapParams()).state
    return home, first


@pytest.mark.parametrize(("stray", "changes"), [
    (0.0, {("moved", "chair")}),
    (1.0, {("missing", "chair")}),
])
def test_a_gone_object_seen_only_in_pieces_where_it_went_moved_if_their_images_fit(
    stray: float, changes: set[tuple[str, str]],
) -> None:
    """The chair moves 2 m and, at its new place, is seen only cut by the image border
    (partial boxes, which never place an object). Pieces whose lifted boxes project onto
    their 2D boxes say where the gone chair went: moved, at its old size, and where its
    box holds the piece and images onto the 2D boxes (at the chair's centre, not the
    piece's, 7.5 cm off). Pieces lifted 1 m off their images (onto a wall behind) say
    nothing: missing."""
    home, first = _chair_mapped()
    moved = [*home, ("chair", (6.6, 1.3, 0.45), CHAIR)]
    session = _cut(_observations(1, moved), "chair", stray)
    update = apply_session(first, session, MapParams())
    assert {(c.type, c.label) for c in diff(first, update.state).changes} == changes
    row = int(np.flatnonzero(update.state.label == "chair")[0])
    if stray == 0.0:
        np.testing.assert_allclose(update.state.position[row, :2], (6.6, 1.3), atol=0.02)
        np.testing.assert_allclose(update.state.size[row], first.size[row])


def test_pieces_never_move_an_object_out_of_view_at_its_place() -> None:
    """The home's one potted plant is out of the patrol's range; another is seen whole
    elsewhere: the plant moved, as a single object of its kind not seen at its place
    may have. Seen only in pieces there, it is no such evidence: it is unobserved."""
    plant = next(o for o in WORLD if o[0] == "potted plant")
    elsewhere = [*WORLD, ("potted plant", (6.0, 1.2, 0.45), plant[2])]
    first = apply_session(MapState.empty(), _with_images(_observations(0, WORLD)),
                          MapParams()).state
    part = patrol(elsewhere, loop_poses(RIGHT_PART, look_at_point=(6.5, 2.0, 0.5)))
    whole = apply_session(first, _with_images(part), MapParams()).state
    assert [(c.type, c.label) for c in diff(first, whole).changes] == [
        ("moved", "potted plant")]
    pieces = apply_session(first, _cut(part, "potted plant"), MapParams()).state
    assert [(c.type, c.label) for c in diff(first, pieces).changes] == [
        ("unobserved", "potted plant")]


@pytest.mark.parametrize(("lifted", "changes"), [
    (True, {("moved", "book")}),
    (False, {("new", "book"), ("unobserved", "book")}),
])
def test_a_lifted_session_glancing_at_a_place_may_find_its_object_moved(
    lifted: bool, changes: set[tuple[str, str]],
) -> None:
    """One of two books turns up elsewhere. The patrol had its old place in view, but
    too briefly to call it gone (no place is, with ``max_miss_probability`` 0). A single
    object of its kind out of view may have moved; in a lifted session, whose detection
    rates come from fewer detections, so may one glanced at: the book moved. From 3D
    boxes such a glance leaves it unobserved, and the other book is new."""
    book = (0.15, 0.21, 0.03)
    home = [*WORLD, ("book", (1.2, 1.0, 0.5), book)]
    moved = [*WORLD, ("book", (6.0, 3.0, 0.5), book)]
    lift = _with_images if lifted else (lambda s: s)
    params = MapParams(max_miss_probability=0.0)
    first = apply_session(MapState.empty(), lift(_observations(0, home)), params).state
    second = apply_session(first, lift(_observations(1, moved)), params).state
    assert {(c.type, c.label) for c in diff(first, second).changes} == changes


def test_a_new_session_object_whose_images_show_a_stronger_new_one_is_that_one() -> None:
    """The first session of a lifted home: a third of the cup's detections are lifted
    0.5 m off and tracked apart. There is no map yet whose objects their 2D boxes could
    show, but they show the cup's own session object (its box images over them better
    than theirs): one cup, all its detections its sightings. Without 2D boxes, two. With
    two thirds lifted off, the session object their images show is the weaker one: only
    a weaker object joins a stronger, so two cups then too."""
    home = [*WORLD[:3], *WORLD[4:], ("cup", (5.8, 1.5, 0.8), (0.08, 0.08, 0.1))]

    def first_session(images: bool, off: float = 1 / 3
                      ) -> tuple[SessionObservations, SessionUpdate]:
        session = (_with_images if images else _lifted)(_observations(0, home))
        det = session.detections
        rows = np.flatnonzero(det.label == "cup")
        center = det.center.copy()
        center[rows[: round(rows.size * off)], 1] -= 0.5
        session = replace(session, detections=replace(det, center=center))
        return session, apply_session(MapState.empty(), session, MapParams())

    session, update = first_session(images=True)
    cup = np.flatnonzero(session.detections.label == "cup")
    assert len(np.unique(update.tracks.detection_track[cup])) == 2
    assert int((update.state.label == "cup").sum()) == 1
    assert len(set(update.detection_object[cup].tolist())) == 1
    assert int(update.detection_object[cup][0]) > 0
    _, plain = first_session(images=False)
    assert int((plain.state.label == "cup").sum()) == 2
    _, most_off = first_session(images=True, off=2 / 3)
    assert int((most_off.state.label == "cup").sum()) == 2


def test_two_new_objects_seen_in_one_frame_stay_two_whatever_their_images_show() -> None:
    """Two cups 0.4 m apart in the first session; the second's 2D boxes are the first's
    (as if the detector had boxed its neighbour), and it is seen only where the first
    is, so it has fewer detections. Its images show the first cup's session object
    better than its own, but the two were detected in the same frames: two cups."""
    cup = (0.08, 0.08, 0.1)
    home = [*WORLD[:3], *WORLD[4:], ("cup", (5.8, 1.5, 0.8), cup), ("cup", (5.8, 1.9, 0.8), cup)]
    session = _with_images(_observations(0, home))
    det = session.detections
    assert det.bbox is not None
    first = np.flatnonzero((det.label == "cup") & (det.center[:, 1] < 1.7))
    second = np.flatnonzero((det.label == "cup") & (det.center[:, 1] >= 1.7))
    by_frame = {int(f): int(r) for f, r in zip(det.frame[first], first, strict=True)}
    pairs = [(r, by_frame[int(det.frame[r])]) for r in second if int(det.frame[r]) in by_frame]
    assert len(pairs) >= 3
    bbox = det.bbox.copy()
    for r, f in pairs:
        bbox[r] = det.bbox[f]
    keep = np.ones(len(det), bool)  # the second only where the first is seen too
    keep[[r for r in second if r not in {p[0] for p in pairs}]] = False
    assert keep[first].sum() > len(pairs)
    cut = replace(det, frame=det.frame[keep], label=det.label[keep],
                  confidence=det.confidence[keep], center=det.center[keep],
                  size=det.size[keep], yaw=det.yaw[keep], partial=det.is_partial[keep],
                  bbox=bbox[keep])
    state = apply_session(MapState.empty(), replace(session, detections=cut),
                          MapParams()).state
    assert int((state.label == "cup").sum()) == 2


def test_glimpses_of_another_labels_box_are_no_object_of_their_own() -> None:
    """The detector also calls the chair a couch: once at 0.75 (lifted, the chair's box)
    and, in the chair's other frames, at 0.5 (glimpses on the chair's 2D boxes). The
    "couch" glimpses cover a stronger detection of another label in their frames: they
    do not make the one "couch" detection an object, and no second couch is mapped."""
    session = _with_images(_observations(0, WORLD))
    det = session.detections
    assert det.bbox is not None
    chairs = np.flatnonzero(det.label == "chair")
    k = chairs[:1]

    def add(a: np.ndarray, b: object) -> np.ndarray:
        return np.concatenate([a, np.asarray(b, dtype=a.dtype)])

    confused = replace(det, frame=add(det.frame, det.frame[k]),
                       label=add(det.label.astype("U12"), ["couch"]),
                       confidence=add(det.confidence, [0.75]),
                       center=add(det.center, det.center[k]), size=add(det.size, det.size[k]),
                       yaw=add(det.yaw, det.yaw[k]), partial=add(det.is_partial, [False]),
                       bbox=add(det.bbox, det.bbox[k]))
    rest = chairs[1:]
    glimpses = Glimpses(frame=det.frame[rest], label=np.full(rest.size, "couch", dtype="U12"),
                        confidence=np.full(rest.size, 0.5), bbox=det.bbox[rest])
    state = apply_session(MapState.empty(),
                          replace(session, detections=confused, glimpses=glimpses),
                          MapParams()).state
    assert int((state.label == "couch").sum()) == 1


def test_a_piece_larger_than_a_gone_object_is_not_where_it_went() -> None:
    """As in ``test_a_gone_object_seen_only_in_pieces_where_it_went_moved_if_their_images_fit``
    the chair is seen at its new place only in pieces, but these are lifted (cut) near
    three times its length: no piece of that chair, which is missing."""
    home, first = _chair_mapped()
    moved = _lifted(_observations(1, [*home, ("chair", (6.6, 1.3, 0.45), CHAIR)]))
    det = moved.detections
    size = det.size.copy()
    size[det.label == "chair", 0] *= 4.0
    session = _cut(replace(moved, detections=replace(det, size=size)), "chair")
    update = apply_session(first, session, MapParams())
    assert {(c.type, c.label) for c in diff(first, update.state).changes} == {
        ("missing", "chair")}


@pytest.mark.parametrize(("misfit", "changes"), [
    (1 / 3, {("moved", "chair")}),
    (2 / 3, {("missing", "chair")}),
])
def test_pieces_say_where_a_gone_object_went_only_if_most_of_them_fit(
    misfit: float, changes: set[tuple[str, str]],
) -> None:
    """The pieces of the moved chair, one session object, with some of their 2D boxes a
    box's width aside of where their lifted boxes image (the depth was of something
    else): a third of them so, and the rest fit: moved; two thirds so: missing."""
    home, first = _chair_mapped()
    session = _cut(_observations(1, [*home, ("chair", (6.6, 1.3, 0.45), CHAIR)]), "chair")
    det = session.detections
    assert det.bbox is not None
    rows = np.flatnonzero(det.label == "chair")
    bbox = det.bbox.copy()
    aside = rows[: round(rows.size * misfit)]
    width = bbox[aside, 2] - bbox[aside, 0]
    bbox[aside, 0] += 1.5 * width
    bbox[aside, 2] += 1.5 * width
    update = apply_session(first, replace(session, detections=replace(det, bbox=bbox)),
                           MapParams())
    assert len(np.unique(update.tracks.detection_track[rows])) == 1
    assert {(c.type, c.label) for c in diff(first, update.state).changes} == changes


def test_a_new_session_object_inside_a_stronger_new_one_of_its_kind_is_a_piece_of_it(
) -> None:
    """``_inside_a_stronger_new``: of the would-be new session objects of a lifted
    session, a weaker chair whose centre lies in a stronger chair's box and that was
    detected in a frame with it is that chair (the box of a chair behind lifted onto the
    one in front); a chair beside it, a cup inside it, a chair inside it never seen with
    it, and one already given a partner are not."""
    from app.domain.map_update import _inside_a_stronger_new
    from app.domain.observations import Detections
    from app.domain.tracking import Tracks

    labels = np.array(["chair", "chair", "chair", "cup", "chair", "chair"])
    centers = np.array([[5.0, 2.5, 0.45], [5.05, 2.5, 0.45], [5.6, 2.5, 0.45],
                        [5.0, 2.5, 0.5], [4.95, 2.5, 0.45], [5.0, 2.55, 0.45]])
    sizes = np.array([CHAIR, CHAIR, CHAIR, (0.08, 0.08, 0.1), CHAIR, CHAIR])
    # the strong chair in frames 0-4; the weak one in 1-2 and its neighbour in 0-2 (with
    # it); the cup in 3-4; a chair inside it in 5-6 (never with it); the last one in 3
    det_track = np.array([0, 0, 0, 0, 0, 1, 1, 2, 2, 2, 3, 3, 4, 4, 5])
    frame = np.array([0, 1, 2, 3, 4, 1, 2, 0, 1, 2, 3, 4, 5, 6, 3])
    tracks = Tracks(label=labels, center=centers, size=sizes, yaw=np.zeros(6),
                    confidence=np.full(6, 0.8),
                    hits=np.bincount(det_track).astype(np.int64), detection_track=det_track,
                    partial=np.zeros(6, bool))
    n = det_track.size
    det = Detections(frame=frame, label=labels[det_track], confidence=np.full(n, 0.8),
                     center=centers[det_track], size=sizes[det_track], yaw=np.zeros(n),
                     partial=np.zeros(n, bool))
    rows = np.arange(6)
    partner = np.array([-1, -1, -1, -1, -1, 7])
    assert _inside_a_stronger_new(tracks, det, rows, partner).tolist() == [
        -1, 0, -1, -1, -1, -1]
    # nothing stronger to stand in: all stay
    equal = replace(tracks, hits=np.full(6, 3, np.int64))
    assert _inside_a_stronger_new(equal, det, rows, partner).tolist() == [-1] * 6
    # no chains: a third chair inside only the weak one (itself a piece) stays new
    chain = Tracks(label=labels[:3], center=np.array([[5.0, 2.5, 0.45], [5.2, 2.5, 0.45],
                                                      [5.4, 2.5, 0.45]]),
                   size=sizes[:3], yaw=np.zeros(3), confidence=np.full(3, 0.8),
                   hits=np.array([4, 3, 2]), detection_track=np.array([0, 1, 2]),
                   partial=np.zeros(3, bool))
    seen = Detections(frame=np.zeros(3, np.int64), label=labels[:3],
                      confidence=np.full(3, 0.8), center=chain.center, size=sizes[:3],
                      yaw=np.zeros(3), partial=np.zeros(3, bool))
    assert _inside_a_stronger_new(chain, seen, np.arange(3), np.full(3, -1)).tolist() == [
        -1, 0, -1]


def test_a_first_lifted_session_maps_a_chair_once_when_another_box_lands_on_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """End to end: in the first lifted session, in half the frames that see the chair, a
    second chair box (of one behind it) is lifted onto it, 5 cm aside: two session
    objects detected together, the second inside the first. One chair is mapped; without
    the rule, two."""
    import app.domain.map_update as map_update

    session = _with_images(_observations(0, WORLD))
    det = session.detections
    chair = np.flatnonzero(det.label == "chair")
    extra = chair[::2]
    center = det.center[extra] + np.array([0.05, 0.0, 0.0])
    more = replace(det, frame=np.concatenate([det.frame, det.frame[extra]]),
                   label=np.concatenate([det.label, det.label[extra]]),
                   confidence=np.concatenate([det.confidence, det.confidence[extra] - 0.05]),
                   center=np.concatenate([det.center, center]),
                   size=np.concatenate([det.size, det.size[extra]]),
                   yaw=np.concatenate([det.yaw, det.yaw[extra]]),
                   partial=np.concatenate([det.is_partial, np.zeros(extra.size, bool)]),
                   bbox=None if det.bbox is None else np.concatenate([det.bbox,
                                                                      det.bbox[extra]]))
    session = replace(session, detections=more)
    update = apply_session(MapState.empty(), session, MapParams())
    chairs = np.flatnonzero(more.label == "chair")
    assert np.unique(update.tracks.detection_track[chairs]).size == 2
    assert int((update.state.label == "chair").sum()) == 1
    # a session of 3D boxes, or of mostly uploaded ones, keeps both (two 3D boxes)
    for boxes in (replace(more, partial=None, bbox=None),
                  replace(more, lifted=np.zeros(len(more), bool))):
        kept = apply_session(MapState.empty(), replace(session, detections=boxes),
                             MapParams()).state
        assert int((kept.label == "chair").sum()) == 2
    monkeypatch.setattr(map_update, "_inside_a_stronger_new",
                        lambda tracks, det, rows, partner: np.full(rows.size, -1))
    plain = apply_session(MapState.empty(), session, MapParams())
    assert int((plain.state.label == "chair").sum()) == 2


def test_showing_leaves_out_detections_that_show_another_object() -> None:
    """``_showing``: the detections of the session objects asked about that do not show
    the map object their session object shows most are taken out (-1); the other session
    objects keep all of theirs."""
    from app.domain.map_update import _showing
    from app.domain.tracking import Tracks

    det_track = np.array([0, 0, 0, 1, 1, -1])
    shows = np.array([4, 4, 2, 2, -1, 4])
    tracks = Tracks(label=np.array(["chair", "chair"]), center=np.zeros((2, 3)),
                    size=np.full((2, 3), 0.5), yaw=np.zeros(2), confidence=np.full(2, 0.8),
                    hits=np.array([3, 2]), detection_track=det_track,
                    partial=np.zeros(2, bool))
    shown = np.array([4, 2])
    assert _showing(tracks, shows, shown, np.array([0])).tolist() == [0, 0, -1, 1, 1, -1]
    assert _showing(tracks, shows, shown, np.array([0, 1])).tolist() == [0, 0, -1, 1, -1, -1]


@pytest.mark.parametrize(("images_follow", "moved"), [(False, False), (True, True)])
def test_a_lifted_object_found_aside_of_its_place_stays_where_its_images_are(
    images_follow: bool, moved: bool,
) -> None:
    """The chair's boxes of the second lifted session are 0.4 m off its place. Where their
    2D boxes still image the chair at its place (the depth was of something beside it),
    it stays there: no move. Where the 2D boxes moved with them, the chair moved."""
    home, first = _chair_mapped()
    there = [*home, ("chair", (5.0, 2.5, 0.45), CHAIR)]
    aside = [*home, ("chair", (5.4, 2.5, 0.45), CHAIR)]
    session = _with_images(_observations(1, aside if images_follow else there))
    if not images_follow:
        det = session.detections
        center = det.center.copy()
        center[det.label == "chair", 0] += 0.4
        session = replace(session, detections=replace(det, center=center))
    update = apply_session(first, session, MapParams())
    row = int(np.flatnonzero(first.label == "chair")[0])
    shift = float(np.linalg.norm(update.state.position[row, :2] - first.position[row, :2]))
    assert (("moved", "chair") in {(c.type, c.label)
                                   for c in diff(first, update.state).changes}) == moved
    assert (shift > 0.3) == moved
    assert bool(update.state.moved[row]) == moved
    if not moved:  # found at its place: as likely there as if seen there
        at_place = apply_session(first, _with_images(_observations(1, there)), MapParams())
        assert update.state.probability[row] == pytest.approx(
            at_place.state.probability[row], abs=0.01)


def test_a_ghost_seen_beside_the_finder_only_in_another_objects_box_is_no_new_object(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """End to end (``_showing``): in the second lifted session, the later half of the
    chair's boxes are lifted 0.6 m off (their 2D boxes still image the chair at its
    place), and so is one box of a second chair, in a frame where the first one was
    found. The ghost shares that frame with the chair's finder, but there its detection
    is the other chair's box, which does not show this chair: the ghost is the chair
    seen again, no new chair. Counting that frame, the two were seen together: a new
    chair."""
    import app.domain.map_update as map_update

    home = [*WORLD, ("chair", (2.8, 2.6, 0.45), CHAIR)]
    first = apply_session(MapState.empty(), _with_images(_observations(0, home)),
                          MapParams()).state
    session = _with_images(_observations(1, home))
    det = session.detections
    chair = np.flatnonzero(det.label == "chair")
    first_chair = chair[np.linalg.norm(det.center[chair, :2] - (5.0, 2.5), axis=1) < 0.3]
    other = np.setdiff1d(chair, first_chair)
    later = first_chair[det.frame[first_chair] > np.median(det.frame[first_chair])]
    center = det.center.copy()
    center[later, 0] += 0.6
    found_in = set(det.frame[np.setdiff1d(first_chair, later)].tolist())
    beside = other[np.isin(det.frame[other], list(found_in))][:1]
    assert beside.size == 1
    center[beside] = (5.6, 2.5, 0.45)
    session = replace(session, detections=replace(det, center=center))
    update = apply_session(first, session, MapParams())
    tracks = update.tracks.detection_track
    assert tracks[beside[0]] == tracks[later[0]]  # one ghost
    assert int((update.state.label == "chair").sum()) == 2
    monkeypatch.setattr(map_update, "_showing",
                        lambda tracks, shows, shown, rows: tracks.detection_track)
    plain = apply_session(first, session, MapParams()).state
    assert int((plain.label == "chair").sum()) == 3
