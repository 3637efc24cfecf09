"""The geometric step of one session (app.geometry.session_changes) on rendered rooms: a
box put on a table is one new cluster, taking it away one missing cluster, and poor input
(no depth, no registration, no overlap) is a warning with no change, never an invented one."""

from __future__ import annotations

import io

import numpy as np
import pytest

from app.domain.geometric_objects import box_coverage
from app.domain.geometry import points_in_boxes
from app.geometry.clustering import MAX_SAMPLE, point_sample
from app.geometry.descriptors import DIMENSIONS
from app.geometry.line_of_sight import clear_share
from app.geometry.reconstruction import (
    DepthFrame,
    Reconstruction,
    ReconstructionParams,
    reconstruct,
)
from app.geometry.registration import transformed
from app.geometry.room import Room, default_room
from app.geometry.session_changes import SessionChanges, StepParams, session_changes
from tests.geometry.test_registration import CAMERA, drift, patrol

VOXEL = 0.02
PARAMS = StepParams(voxel=VOXEL)
BOX = ((0.85, 1.5, 0.87), (0.16, 0.12, 0.24))  # on the default room's first table


def room_with_box(box: bool) -> Room:
    room = default_room()
    if box:
        room.add_box(*BOX)
    return room


@pytest.fixture(scope="module")
def sessions() -> dict[str, Reconstruction]:
    """The room without the box (two patrols) and with it."""
    params = ReconstructionParams(voxel_size=VOXEL)
    return {
        "empty": reconstruct(patrol(room_with_box(False), 40, 0.0), params),
        "empty again": reconstruct(patrol(room_with_box(False), 40, 0.3), params),
        "box": reconstruct(patrol(room_with_box(True), 40, 0.3), params),
    }


def in_box(points: np.ndarray, center: np.ndarray, size: np.ndarray, yaw: float,
           margin: float) -> bool:
    """Whether every point lies in the box grown by ``margin``."""
    n = len(points)
    return bool(points_in_boxes(points, np.tile(center, (n, 1)),
                                np.tile(np.asarray(size) + 2 * margin, (n, 1)),
                                np.full(n, yaw)).all())


def near_box(center: np.ndarray) -> bool:
    return bool(np.linalg.norm(np.asarray(center) - np.asarray(BOX[0])) < 0.08)


def test_the_reference_session_gives_segments_and_no_change(
        sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["box"], None, params=PARAMS)
    assert out.registered and not out.compared
    assert (len(out.new), len(out.missing)) == (0, 0)
    assert any(near_box(c) for c in out.segments.center), out.segments.center
    assert "reference" in out.warnings[0]


def test_nothing_changed_gives_no_change(sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["empty again"], sessions["empty"], params=PARAMS)
    assert out.registered and out.compared and not out.warnings
    assert (len(out.new), len(out.missing)) == (0, 0), out.summary()


def test_a_box_put_on_the_table_is_one_new_cluster(sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["box"], sessions["empty"], params=PARAMS)
    assert (len(out.new), len(out.missing)) == (1, 0), (out.summary(), out.new.center)
    assert near_box(out.new.center[0]), out.new.center
    assert np.allclose(np.sort(out.new.size[0]), np.sort(BOX[1]), atol=0.04), out.new.size


def test_the_box_taken_away_is_one_missing_cluster(sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["empty again"], sessions["box"], params=PARAMS)
    assert (len(out.new), len(out.missing)) == (0, 1), (out.summary(), out.missing.center)
    assert near_box(out.missing.center[0])


def test_a_drifted_session_is_registered_first(sessions: dict[str, Reconstruction]) -> None:
    moved = transformed(sessions["box"], drift(0.04, -0.03, 1.5))
    out = session_changes(moved, sessions["empty"], params=PARAMS)
    assert out.registered and (len(out.new), len(out.missing)) == (1, 0), out.summary()
    assert near_box(out.new.center[0])


def test_no_depth_is_a_warning_and_no_change(sessions: dict[str, Reconstruction]) -> None:
    blank = reconstruct([DepthFrame(np.zeros((240, 320), np.float32), CAMERA.fx, CAMERA.fy,
                                    CAMERA.cx, CAMERA.cy, np.eye(4))] * 3)
    out = session_changes(blank, sessions["empty"], params=PARAMS)
    assert not out.registered and out.evidence(blank) is None
    assert "too little depth" in out.warnings[0]


def test_a_failed_registration_is_a_warning_and_no_change(
        sessions: dict[str, Reconstruction]) -> None:
    far = transformed(sessions["box"], drift(20.0, 0.0, 0.0))
    out = session_changes(far, sessions["empty"], params=PARAMS)
    assert not out.registered and out.evidence(far) is None
    assert "registration to the site's reference failed" in out.warnings[0]
    assert (len(out.new), len(out.missing)) == (0, 0)


def test_too_little_overlap_is_a_warning_and_no_change(
        sessions: dict[str, Reconstruction]) -> None:
    # the previous session looked somewhere else: nothing to compare with
    elsewhere = transformed(sessions["empty"], drift(30.0, 0.0, 0.0))
    out = session_changes(sessions["box"], sessions["empty"], elsewhere, np.eye(4), PARAMS)
    assert out.registered and not out.compared
    assert "too little overlap" in out.warnings[0]
    assert (len(out.new), len(out.missing)) == (0, 0)


def test_changes_round_trip(sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["box"], sessions["empty"], params=PARAMS)
    back = SessionChanges.from_bytes(out.to_bytes())
    assert back.summary() == out.summary()
    assert np.array_equal(back.new.center, out.new.center)
    assert np.array_equal(back.transform, out.transform)
    # the clusters' view descriptors and point counts, for the map's appearance models
    assert out.new.views is not None and out.new.points is not None
    assert out.new.views.shape == (1, DIMENSIONS) and np.isfinite(out.new.views).all()
    assert out.new.points[0] >= PARAMS.change_params().clusters.min_points
    assert back.new.views is not None and np.array_equal(back.new.views, out.new.views)
    assert back.segments.views is not None
    assert back.segments.views.shape == (len(out.segments), DIMENSIONS)
    # a bounded sample of each change's points, in its box, read back to the bit; none
    # of the segments (latent geometry, never shown)
    assert out.new.samples is not None and back.new.samples is not None
    (sample,) = out.new.samples
    assert 0 < len(sample) <= MAX_SAMPLE and np.array_equal(back.new.samples[0], sample)
    assert np.array_equal(sample, np.round(sample, 3)), "rounded to the millimetre"
    assert in_box(sample, out.new.center[0], out.new.size[0], out.new.yaw[0], 0.002)
    assert back.missing.samples == () and back.segments.samples is None


def test_the_box_put_back_looks_like_the_box_taken(sessions: dict[str, Reconstruction]
                                                   ) -> None:
    """Seed 001 III-B: the missing cluster's view and the new cluster's view of one box
    (two patrols) are within the match distance, and nearer to each other than the box
    is to any other thing standing in the room (a box of similar size on the other side
    of the table comes within the distance too: matching is against the models of gone
    objects only)."""
    put = session_changes(sessions["box"], sessions["empty"], params=PARAMS)
    taken = session_changes(sessions["empty again"], sessions["box"], params=PARAMS)
    assert put.new.views is not None and taken.missing.views is not None
    limit = PARAMS.change_params().match_distance
    own = float(np.linalg.norm(put.new.views[0] - taken.missing.views[0]))
    assert own < limit
    segs = put.segments.views
    assert segs is not None
    others = [np.linalg.norm(v - put.new.views[0]) for c, v in
              zip(put.segments.center, segs, strict=True)
              if not near_box(c) and np.isfinite(v).all()]
    assert others and min(others) > own, (own, others)
    assert np.median(others) > 2 * limit, others


def test_changes_of_the_first_format_read_without_views(
        sessions: dict[str, Reconstruction]) -> None:
    out = session_changes(sessions["box"], sessions["empty"], params=PARAMS)
    with np.load(io.BytesIO(out.to_bytes())) as npz:
        arrays = {k: npz[k] for k in npz.files if not k.endswith(("_views", "_points"))}
    arrays["format"] = np.int64(1)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    old = SessionChanges.from_bytes(buffer.getvalue())
    assert old.new.views is None and old.segments.views is None
    assert old.new.samples is None
    assert np.array_equal(old.new.center, out.new.center)


def test_the_step_is_deterministic(sessions: dict[str, Reconstruction]) -> None:
    runs = [session_changes(sessions["box"], sessions["empty"], params=PARAMS)
            for _ in range(2)]
    assert np.array_equal(runs[0].segments.center, runs[1].segments.center)
    assert np.array_equal(runs[0].new.center, runs[1].new.center)
    assert runs[0].new.samples is not None and runs[1].new.samples is not None
    assert np.array_equal(runs[0].new.samples[0], runs[1].new.samples[0])


def test_the_evidence_tells_the_space_observed_in_the_reference_frame(
        sessions: dict[str, Reconstruction]) -> None:
    """The map asks the session's observed space at places of the reference frame (for
    latent geometry it did not show): a drifted patrol answers for the place it saw, once
    registered, as the undrifted one does."""
    moved = transformed(sessions["empty again"], drift(0.04, -0.03, 1.5))
    out = session_changes(moved, sessions["empty"], params=PARAMS)
    ev = out.evidence(moved)
    assert ev is not None
    on_table = np.array([BOX[0], np.add(BOX[0], [0, 10.0, 0])])  # and behind a wall
    share = box_coverage(ev.surface, on_table, np.array([BOX[1]] * 2), np.zeros(2))
    assert share[0] >= 0.9 and share[1] == 0.0, share
    rng = np.random.default_rng(5)
    places = rng.uniform([-2.0, -2.0, 0.1], [2.0, 2.0, 2.0], (2000, 3))
    want = sessions["empty again"].is_observed(places)
    assert want.mean() > 0.3
    assert np.mean(ev.surface.is_observed(places) == want) > 0.95


def test_a_sample_is_bounded_deterministic_and_spread() -> None:
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.2, 0.2, (20000, 3))
    sample = point_sample(points)
    assert 0.5 * MAX_SAMPLE <= len(sample) <= MAX_SAMPLE
    assert np.array_equal(point_sample(points[::-1]), sample), "independent of the order"
    assert np.array_equal(sample, np.unique(sample, axis=0)), "sorted, no duplicates"
    assert np.ptp(sample, axis=0).min() > 0.3, "spread over the whole cloud"
    few = np.array([[0.00049, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0004, 0.0, 0.0]])
    assert point_sample(few).tolist() == [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    # a long thin cluster (a 1 m rod) keeps most of the budget too, not a few cells
    rod = np.stack([np.linspace(0.0, 1.0, 10_000), np.zeros(10_000), np.zeros(10_000)], 1)
    assert 0.9 * MAX_SAMPLE <= len(point_sample(rod)) <= MAX_SAMPLE


def test_a_place_behind_a_wall_is_not_in_clear_sight(sessions: dict[str, Reconstruction]
                                                     ) -> None:
    rec = sessions["empty"]
    inside = np.array([[1.0, 0.9, 0.9], [1.05, 0.85, 0.95]])
    behind_wall = inside + np.array([0.0, 10.0, 0.0])  # outside the room, behind a wall
    assert clear_share(inside, rec) == 1.0
    assert clear_share(behind_wall, rec) == 0.0
