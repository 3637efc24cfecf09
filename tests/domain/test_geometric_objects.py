"""Class-agnostic geometric objects in the map (app.domain.geometric_objects)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pytest

from app.domain.appearance import AppearanceModels
from app.domain.diff import diff
from app.domain.geometric_objects import (
    UNKNOWN_LABEL,
    GeometricBoxes,
    GeometricEvidence,
    GeometryParams,
    apply_geometry,
    box_coverage,
    is_latent,
    lies_on,
    points_inside,
)
from app.domain.map_state import MapState, ObjectState


@dataclass(frozen=True)
class Surface:
    """The session's points, and the space it observed: the axis-aligned boxes
    ``observed`` as (low corner, high corner) (none: it observed nothing)."""

    points: np.ndarray
    observed: tuple[tuple[list[float], list[float]], ...] = ()

    def is_observed(self, xyz: np.ndarray) -> np.ndarray:
        out = np.zeros(len(xyz), bool)
        for low, high in self.observed:
            out |= np.all((xyz >= low) & (xyz <= high), axis=1)
        return out


def boxes(*rows: tuple[list[float], list[float]]) -> GeometricBoxes:
    if not rows:
        return GeometricBoxes.empty()
    return GeometricBoxes(np.array([r[0] for r in rows], float),
                          np.array([r[1] for r in rows], float), np.zeros(len(rows)))


def cube_points(center: list[float], size: float, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(0)
    return (np.asarray(center) + rng.uniform(-size / 2, size / 2, (n, 3))).astype(np.float32)


def evidence(new: GeometricBoxes | None = None, missing: GeometricBoxes | None = None,
             segments: GeometricBoxes | None = None, moves: list[tuple[int, int]] = (),
             points: np.ndarray | None = None,
             observed: tuple[tuple[list[float], list[float]], ...] = ()) -> GeometricEvidence:
    return GeometricEvidence(
        new=new or GeometricBoxes.empty(), missing=missing or GeometricBoxes.empty(),
        segments=segments or GeometricBoxes.empty(),
        moves=np.array(moves, np.int64).reshape(-1, 2),
        surface=Surface(points if points is not None else np.zeros((0, 3), np.float32),
                        observed))


def one_object(label: str, center: list[float], size: list[float], hits: int = 3,
               state: ObjectState = ObjectState.ACTIVE, probability: float = 0.6) -> MapState:
    return MapState.rows(
        1, 2, number=np.array([1]), label=np.array([label]), position=np.array([center], float),
        size=np.array([size], float), probability=np.array([probability]),
        state=np.array([state], np.int8), present=np.array([True]), hits=np.array([hits]),
        confidence=np.array([0.9]), total_hits=np.array([hits]))


def test_a_new_cluster_on_nothing_is_a_new_unknown_object() -> None:
    before = MapState.empty()
    out = apply_geometry(before, before, evidence(new=boxes(([1.0, 2.0, 0.8], [0.1, 0.1, 0.2]))))
    state = out.state
    assert state.label.tolist() == [UNKNOWN_LABEL]
    assert state.state.tolist() == [ObjectState.ACTIVE]
    assert state.probability[0] == pytest.approx(0.4)  # seed 003 eq. 1 with c = 0.8
    d = diff(before, state)
    assert d.counts["new"] == 1 and d.changes[0].label == UNKNOWN_LABEL


def test_segments_are_latent_silent_until_a_missing_cluster_lies_on_them() -> None:
    empty = MapState.empty()
    seg = boxes(([1.0, 2.0, 0.8], [0.1, 0.1, 0.2]))
    first = apply_geometry(empty, empty, evidence(segments=seg)).state
    assert is_latent(first).tolist() == [True]
    assert first.state.tolist() == [ObjectState.UNKNOWN]
    assert sum(diff(empty, first).counts.values()) == 0

    # the next session: still there (points inside): stays latent, nothing reported
    still = apply_geometry(first, first, evidence(
        segments=seg, points=cube_points([1.0, 2.0, 0.8], 0.08))).state
    assert len(still) == 1 and still.state.tolist() == [ObjectState.UNKNOWN]
    assert diff(first, still).counts == {"new": 0, "missing": 0, "moved": 0,
                                          "unobserved": 0, "unchanged": 0}

    # then gone: a verified missing cluster on it
    gone = apply_geometry(still, still, evidence(
        missing=boxes(([1.01, 2.0, 0.79], [0.09, 0.1, 0.18])))).state
    d = diff(still, gone)
    assert d.counts["missing"] == 1 and d.changes[0].label == UNKNOWN_LABEL
    assert gone.state.tolist() == [ObjectState.INACTIVE] and not gone.present[0]


def test_an_unknown_object_is_active_where_its_box_is_filled_and_unknown_otherwise() -> None:
    obj = one_object(UNKNOWN_LABEL, [0.0, 0.0, 0.5], [0.2, 0.2, 0.2], hits=1, probability=0.4)
    # what apply_session leaves: the detector cannot see it, so it is unknown
    after = replace(obj, state=np.array([ObjectState.UNKNOWN], np.int8))
    filled = apply_geometry(obj, after, evidence(points=cube_points([0.0, 0.0, 0.5], 0.18)))
    assert filled.state.state.tolist() == [ObjectState.ACTIVE]
    assert filled.state.probability[0] == pytest.approx((0.8 + 0.05 + 0.4) / 2)  # eq. 3
    # nothing inside (not looked at, or no verified miss): unknown, p unchanged, never missing
    empty = apply_geometry(obj, after, evidence())
    assert empty.state.state.tolist() == [ObjectState.UNKNOWN]
    assert empty.state.probability[0] == pytest.approx(0.4)
    assert diff(obj, empty.state).counts["missing"] == 0


def test_a_missing_and_a_new_cluster_of_one_shape_are_a_move() -> None:
    obj = one_object(UNKNOWN_LABEL, [0.0, 0.0, 0.5], [0.2, 0.2, 0.2], hits=0, probability=0.4)
    ev = evidence(missing=boxes(([0.0, 0.0, 0.5], [0.2, 0.2, 0.2])),
                  new=boxes(([2.0, 1.0, 0.5], [0.2, 0.2, 0.2])), moves=[(0, 0)])
    out = apply_geometry(obj, obj, ev)
    assert len(out.state) == 1 and out.moved.tolist() == [1]
    d = diff(obj, out.state)
    assert d.counts["moved"] == 1 and d.counts["new"] == 0 and d.counts["missing"] == 0
    assert out.state.position[0].tolist() == [2.0, 1.0, 0.5]


def test_clusters_on_labelled_objects_confirm_them() -> None:
    before = MapState.empty()
    cup = replace(one_object("cup", [1.0, 1.0, 0.8], [0.08, 0.08, 0.1], probability=0.35),
                  confidence=np.array([0.7]))
    out = apply_geometry(before, cup, evidence(new=boxes(([1.01, 1.0, 0.8], [0.08, 0.08, 0.1]))))
    assert len(out.state) == 1 and out.confirmed_new.tolist() == [1]
    assert out.state.confidence[0] == pytest.approx(1 - 0.3 * 0.2)
    assert out.state.probability[0] == pytest.approx(0.5 * (1 - 0.3 * 0.2))  # eq. 1, raised

    missed = replace(cup, state=np.array([ObjectState.INACTIVE], np.int8),
                     present=np.array([False]))
    out = apply_geometry(cup, missed, evidence(missing=boxes(([1.0, 1.0, 0.8], [0.1] * 3))))
    assert out.confirmed_missing.tolist() == [1] and out.unattributed_missing == 0


def test_missing_geometry_that_lies_on_nothing_is_counted() -> None:
    empty = MapState.empty()
    out = apply_geometry(empty, empty, evidence(missing=boxes(([0.0, 0.0, 0.5], [0.1] * 3))))
    assert out.unattributed_missing == 1 and len(out.state) == 0


def test_lies_on_and_points_inside() -> None:
    on = lies_on(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.full((2, 3), 0.1),
                 np.array([[0.04, 0.0, 0.0]]), np.array([[0.05, 0.05, 0.05]]), np.zeros(1),
                 0.05)
    assert on.tolist() == [[True], [False]]
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.095], [0.3, 0.0, 0.0]], np.float32)
    # the bottom 2 cm of the box do not count (the table under the object)
    assert points_inside(pts, np.zeros((1, 3)), np.full((1, 3), 0.2), np.zeros(1),
                         0.02).tolist() == [1]


def test_a_new_cluster_next_to_latent_geometry_is_still_new() -> None:
    # the table's clutter was latent geometry; a bottle put among it is a new object
    clutter = one_object(UNKNOWN_LABEL, [0.0, 0.0, 0.8], [0.5, 0.4, 0.1], hits=0,
                         state=ObjectState.UNKNOWN, probability=0.4)
    bottle = ([0.1, 0.05, 0.85], [0.08, 0.08, 0.18])
    out = apply_geometry(clutter, clutter, evidence(
        new=boxes(bottle), points=cube_points([0.0, 0.0, 0.8], 0.09)))
    assert out.new_unknown.tolist() == [2] and out.retired.size == 0
    d = diff(clutter, out.state)
    assert d.counts["new"] == 1 and d.counts["missing"] == 0
    # the bottle taken elsewhere: the missing cluster lies on it and on the clutter, and
    # the reported bottle is the one that moved
    moved = apply_geometry(out.state, out.state, evidence(
        missing=boxes(bottle), new=boxes(([2.0, 0.0, 0.85], [0.08, 0.08, 0.18])),
        moves=[(0, 0)]))
    assert moved.moved.tolist() == [2] and moved.new_unknown.size == 0
    assert diff(out.state, moved.state).counts["moved"] == 1


def test_a_detection_on_latent_geometry_is_a_new_labelled_object() -> None:
    # latent geometry on a table is not a bottle seen under another name: a bottle the
    # detector finds there later is a new object
    from app.domain.map_update import MapParams, apply_session
    from tests.domain.factories import detections, frames, look_at, session

    poses = [look_at((0, -2, 1.2), (0, 0, 0.8)) for _ in range(6)]
    table = [(i, "dining table", (0, 0, 0.375), (1.2, 0.8, 0.75)) for i in range(6)]
    first = apply_session(MapState.empty(), session(frames(poses), detections(table)),
                          MapParams())
    latent = apply_geometry(MapState.empty(), first.state, evidence(
        segments=boxes(([0.1, 0.0, 0.85], [0.08, 0.08, 0.2])))).state
    assert is_latent(latent).sum() == 1
    bottle = [(i, "bottle", (0.1, 0.0, 0.85), (0.08, 0.08, 0.2)) for i in range(6)]
    second = apply_session(latent, session(frames(poses), detections(table + bottle)),
                           MapParams()).state
    d = diff(latent, second)
    assert d.counts["new"] == 1 and d.changes[0].label == "bottle", d.counts


VIEW = np.linspace(0.0, 1.0, 8)  # a view descriptor (any dimension the models share)


def viewed(b: GeometricBoxes, *views: np.ndarray) -> GeometricBoxes:
    return replace(b, views=np.stack(views), points=np.full(len(b), 120, np.int64))


def test_a_gone_object_found_elsewhere_sessions_later_is_one_move() -> None:
    """Seed 001 III-B: the new cluster is matched to the stored views of gone objects,
    not only to the missing clusters of its own session pair."""
    models = AppearanceModels()
    empty = MapState.empty()
    put = apply_geometry(empty, empty, evidence(
        new=viewed(boxes(([1.0, 0.0, 0.15], [0.3, 0.2, 0.3])), VIEW)), models=models)
    models = models.with_sightings(put.sightings)
    assert [s.kind for s in put.sightings] == ["new"] and len(models.views[1]) == 1
    taken = apply_geometry(put.state, put.state, evidence(
        missing=viewed(boxes(([1.0, 0.0, 0.15], [0.3, 0.2, 0.3])), VIEW + 0.05)),
        models=models)
    models = models.with_sightings(taken.sightings)
    assert taken.gone.tolist() == [1] and not taken.state.present[0]
    away = apply_geometry(taken.state, taken.state, evidence(), models=models)
    far = viewed(boxes(([-1.0, 2.0, 0.15], [0.3, 0.2, 0.3])), VIEW + 0.1)
    back = apply_geometry(away.state, away.state, evidence(new=far), models=models)
    assert back.reidentified.tolist() == [1] and back.new_unknown.size == 0
    d = diff(put.state, back.state)
    assert (d.counts["moved"], d.counts["new"], d.counts["missing"]) == (1, 0, 0)
    assert back.state.position[0].tolist() == [-1.0, 2.0, 0.15]
    assert back.state.moved[0] and back.state.departures[0] == 1

    # another shape there is another object: new, and the box stays gone
    other = viewed(boxes(([-1.0, 2.0, 0.15], [0.3, 0.2, 0.3])), VIEW[::-1] * 3)
    not_it = apply_geometry(away.state, away.state, evidence(new=other), models=models)
    assert not_it.reidentified.size == 0 and not_it.new_unknown.tolist() == [2]
    assert not not_it.state.present[0]


def test_a_new_cluster_on_latent_geometry_replaces_it_so_a_later_move_has_one_owner() -> None:
    empty = MapState.empty()
    where = ([0.0, 0.0, 0.85], [0.1, 0.1, 0.2])
    latent = apply_geometry(empty, empty, evidence(segments=viewed(boxes(where), VIEW))).state
    put = apply_geometry(latent, latent, evidence(new=viewed(boxes(where), VIEW)))
    assert put.new_unknown.tolist() == [2] and put.retired.tolist() == [1]
    assert put.state.present.tolist() == [False, True]
    assert sum(diff(latent, put.state).counts[k] for k in ("missing", "unobserved")) == 0
    moved = apply_geometry(put.state, put.state, evidence(
        missing=boxes(where), new=boxes(([2.0, 0.0, 0.85], [0.1, 0.1, 0.2])), moves=[(0, 0)]))
    assert moved.moved.tolist() == [2] and moved.new_unknown.size == 0


def test_latent_geometry_ages_only_in_sessions_that_observed_its_place() -> None:
    """Latent geometry is retired, silently, at exactly ``latent_sessions`` sessions that
    observed its box without showing it since it was last shown; sessions that did not
    look there (another room, the place half hidden) or that showed it (its surface, a
    segment on it) do not age it."""
    empty = MapState.empty()
    where = [1.0, 2.0, 0.8]
    first = apply_geometry(empty, empty, evidence(
        segments=viewed(boxes((where, [0.1, 0.1, 0.2])), VIEW)))
    limit = GeometryParams().latent_sessions
    room = (([0.5, 1.5, 0.0], [1.5, 2.5, 1.5]),)  # the box's place, observed
    other_room = (([-4.0, -4.0, 0.0], [-1.0, -1.0, 2.5]),)
    low_third = (([0.5, 1.5, 0.0], [1.5, 2.5, 0.75]),)  # a third of the box: < coverage
    state, models = first.state, AppearanceModels().with_sightings(first.sightings)

    def session(**kw: Any) -> tuple[str, ...]:
        """One session applied; the kinds of its sightings."""
        nonlocal state, models
        out = apply_geometry(state, state, evidence(**kw), models=models)
        assert out.retired.size == 0 and out.state.present.tolist() == [True]
        assert sum(diff(state, out.state).counts.values()) == 0
        state, models = out.state, models.with_sightings(out.sightings)
        return tuple(x.kind for x in out.sightings)

    for _ in range(2 * limit):  # patrols that did not observe its place: no sighting
        assert session(observed=other_room) == ()
        assert session(observed=low_third) == ()
    for k in range(1, limit):  # one short of the limit, with unobserved sessions between
        assert session(observed=room) == ("absent",) and models.absent == {1: k}
        assert session(observed=other_room) == ()
    # shown again, by its surface or a segment on it: the count starts anew
    assert session(observed=room, points=cube_points(where, 0.08)) == ("seen",)
    assert models.absent == {}
    for _ in range(limit - 1):
        assert session(observed=room) == ("absent",)
    seg = viewed(boxes(([1.01, 2.0, 0.8], [0.1, 0.1, 0.2])), VIEW + 0.5)
    assert session(observed=room, segments=seg) == ("seen",) and models.absent == {}
    for _ in range(limit - 1):
        assert session(observed=room) == ("absent",)
    # the limit-th session that observed it without showing it retires it
    last = apply_geometry(state, state, evidence(observed=room), models=models)
    assert last.retired.tolist() == [1] and last.state.present.tolist() == [False]
    assert [x.kind for x in last.sightings] == ["absent"]
    assert sum(diff(state, last.state).counts.values()) == 0


def test_box_coverage_is_the_observed_share_of_a_boxs_space() -> None:
    # observed: y from 0.15 on. A box 0.6 long along x reaches y = 0.15 only turned by
    # 90 degrees (a third of its places, at +0.2); centred at y = 0.2, two thirds
    surface = Surface(np.zeros((0, 3), np.float32), (([-1.0, 0.15, -1.0], [1.0, 1.0, 1.0]),))
    share = box_coverage(surface, np.array([[0, 0, 0], [0, 0, 0], [0, 0.2, 0]], float),
                         np.array([[0.6, 0.3, 0.3]] * 3), np.array([0.0, np.pi / 2, 0.0]))
    assert share.tolist() == pytest.approx([0.0, 9 / 27, 18 / 27])
    assert box_coverage(surface, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)).size == 0


def test_a_confirmed_labelled_object_gets_the_clusters_box_in_its_sighting() -> None:
    cup = one_object("cup", [1.0, 1.0, 0.8], [0.08, 0.08, 0.1])
    sample = np.array([[0.99, 0.97, 0.76], [1.02, 1.03, 0.85]])
    cluster = replace(viewed(boxes(([1.01, 1.0, 0.8], [0.07, 0.09, 0.11])), VIEW),
                      samples=(sample,))
    out = apply_geometry(cup, cup, evidence(new=cluster))
    (seen,) = out.sightings
    assert (seen.number, seen.kind, seen.points) == (1, "confirmed", 120)
    assert seen.size.tolist() == [0.07, 0.09, 0.11] and len(seen.views) == 1
    assert seen.sample is not None and seen.sample.tolist() == sample.tolist()


def test_points_inside_matches_a_box_by_box_count() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (3000, 3)).astype(np.float32)
    center = rng.uniform(-0.8, 0.8, (40, 3))
    size = rng.uniform(0.05, 0.6, (40, 3))
    yaw = rng.uniform(-np.pi, np.pi, 40)
    from app.domain.geometry import points_in_boxes
    want = [int(np.count_nonzero(points_in_boxes(
        pts.astype(np.float64), np.tile(center[i] + [0, 0, 0.01], (len(pts), 1)),
        np.tile(np.maximum(size[i] - [0, 0, 0.02], 1e-3), (len(pts), 1)),
        np.full(len(pts), yaw[i])))) for i in range(40)]
    assert points_inside(pts, center, size, yaw, 0.02).tolist() == want
    assert sum(want) > 0


def test_a_robot_sent_unknown_detection_is_an_object_geometry_answers_for() -> None:
    """The contract's ``unknown`` is what cannot be attributed to a label; a robot's
    detection so labelled is mapped, and then, like geometry's own, only geometry says
    whether it is still there (the detector cannot be expected to see it again)."""
    from app.domain.map_update import MapParams, apply_session
    from tests.domain.factories import detections, frames, look_at, session

    poses = [look_at((0, -2, 1.2), (0, 0, 0.8)) for _ in range(6)]
    parcel = [(i, UNKNOWN_LABEL, (0.0, 0.0, 0.2), (0.3, 0.2, 0.4)) for i in range(6)]
    first = apply_session(MapState.empty(), session(frames(poses), detections(parcel)),
                          MapParams()).state
    assert first.label.tolist() == [UNKNOWN_LABEL] and first.total_hits[0] > 0
    # not detected again: the labelled update leaves it unknown, never missing
    unseen = apply_session(first, session(frames(poses), detections([])), MapParams()).state
    assert unseen.state.tolist() == [ObjectState.UNKNOWN]
    assert diff(first, unseen).counts["missing"] == 0
    # geometry that finds its place empty reports it gone
    gone = apply_geometry(first, unseen, evidence(
        missing=boxes(([0.0, 0.0, 0.2], [0.3, 0.2, 0.4]))))
    assert gone.gone.tolist() == [1]
    assert diff(first, gone.state).counts["missing"] == 1
