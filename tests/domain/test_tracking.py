"""Within-session tracking (seed 003 eq. 2, one-to-one per frame) and fragment merging."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from app.domain.observations import Detections
from app.domain.tracking import area_of_influence, influence_radius, size_spread, track

CUP = (0.08, 0.08, 0.1)
CHAIR = (0.45, 0.45, 0.9)


Row = tuple[int, str, Sequence[float], Sequence[float]]


def _dets(rows: Sequence[Row]) -> Detections:
    return Detections(
        frame=np.array([r[0] for r in rows], dtype=np.int64),
        label=np.array([r[1] for r in rows], dtype=str),
        confidence=np.full(len(rows), 0.8),
        center=np.array([r[2] for r in rows], dtype=np.float64),
        size=np.array([r[3] for r in rows], dtype=np.float64),
        yaw=np.zeros(len(rows)),
    )


def test_area_of_influence_is_alpha_times_the_diagonal() -> None:
    size = np.array([[0.3, 0.4, 1.2]])
    np.testing.assert_allclose(area_of_influence(size, 0.9), [0.9 * 1.3])
    # the merge radius caps it: chairs around a table stand closer than their diagonal
    assert influence_radius(np.array([CHAIR]))[0] <= 0.3


def test_two_cups_side_by_side_stay_two() -> None:
    rows: list[Row] = []
    for f in range(10):
        rows.append((f, "cup", (1.0, 2.0, 0.8), CUP))
        rows.append((f, "cup", (1.1, 2.0, 0.8), CUP))
    tracks = track(_dets(rows))
    assert len(tracks) == 2
    np.testing.assert_array_equal(np.sort(tracks.hits), [10, 10])
    xs = np.sort(tracks.center[:, 0])
    np.testing.assert_allclose(xs, [1.0, 1.1], atol=1e-9)


def test_a_noisy_track_is_one_object_at_the_mean() -> None:
    rng = np.random.default_rng(7)
    rows: list[Row] = [
        (f, "cup", (np.array([3.0, 1.0, 0.75]) + rng.normal(0.0, 0.03, 3)).tolist(),
         (np.array(CUP) * rng.normal(1.0, 0.1, 3)).tolist())
        for f in range(40)
    ]
    tracks = track(_dets(rows))
    assert len(tracks) == 1
    assert tracks.hits[0] == 40
    np.testing.assert_allclose(tracks.center[0], [3.0, 1.0, 0.75], atol=0.02)
    assert 0.05 < size_spread(_dets(rows), tracks) < 0.2


def test_chairs_around_a_table_are_not_swallowed_by_one_sphere() -> None:
    # the first chair is seen alone, then both: 0.58 m apart, closer than α·diagonal
    rows: list[Row] = [(f, "chair", (8.42, 3.48, 0.45), CHAIR) for f in range(3)]
    rows += [(3, "chair", (9.0, 3.45, 0.45), CHAIR)]
    rows += [(f, "chair", c, CHAIR) for f in range(4, 8) for c in ((8.42, 3.48, 0.45),
                                                                    (9.0, 3.45, 0.45))]
    tracks = track(_dets(rows))
    assert len(tracks) == 2
    np.testing.assert_array_equal(np.sort(tracks.hits), [5, 7])


def test_a_label_confusion_joins_the_object_it_was_seen_on() -> None:
    # a chair named "couch" in two frames in which the chair itself was not reported
    rows: list[Row] = [(f, "chair", (2.0, 1.0, 0.45), CHAIR) for f in range(8)]
    rows[3] = (3, "couch", (2.02, 1.01, 0.46), CHAIR)
    rows[6] = (6, "couch", (1.99, 0.98, 0.44), CHAIR)
    tracks = track(_dets(rows))
    assert len(tracks) == 1
    assert tracks.label[0] == "chair"
    assert tracks.hits[0] == 8


def test_different_objects_of_different_labels_at_one_place_stay_apart() -> None:
    # a cup on a table: both seen in the same frames, very different boxes
    rows: list[Row] = []
    for f in range(6):
        rows.append((f, "dining table", (2.0, 2.0, 0.38), (1.2, 0.8, 0.76)))
        rows.append((f, "cup", (2.1, 2.0, 0.8), CUP))
    tracks = track(_dets(rows))
    assert sorted(tracks.label.tolist()) == ["cup", "dining table"]


def test_every_detection_gets_a_track() -> None:
    rows: list[Row] = [
        (0, "cup", (0.0, 0.0, 0.0), CUP),
        (1, "bottle", (5.0, 5.0, 0.0), (0.07, 0.07, 0.25)),
    ]
    tracks = track(_dets(rows))
    assert np.all(tracks.detection_track >= 0)
    assert len(tracks) == 2


def test_partial_detections_count_but_do_not_shape_the_box() -> None:
    """A chair seen whole in two frames and cut by the image border in three (its lifted
    box 0.4 m off): one track of five hits whose box is the whole views'; a track of
    partial detections only is marked ``partial``."""
    rows: list[Row] = [(0, "chair", (2.0, 1.0, 0.45), CHAIR), (1, "chair", (2.0, 1.0, 0.45), CHAIR)]
    rows += [(f, "chair", (2.0, 1.2, 0.45), (0.45, 0.3, 0.9)) for f in (2, 3, 4)]
    rows += [(f, "cup", (5.0, 1.0, 0.8), CUP) for f in (0, 1)]
    dets = _dets(rows)
    partial = np.array([False, False, True, True, True, True, True])
    tracks = track(replace(dets, partial=partial))
    assert len(tracks) == 2
    chair = int(np.flatnonzero(tracks.label == "chair")[0])
    cup = 1 - chair
    assert tracks.hits[chair] == 5
    np.testing.assert_allclose(tracks.center[chair], [2.0, 1.0, 0.45], atol=1e-3)
    np.testing.assert_allclose(tracks.size[chair], CHAIR, atol=1e-3)
    assert not tracks.partial[chair] and tracks.partial[cup]
    np.testing.assert_allclose(tracks.center[cup], [5.0, 1.0, 0.8])
    # without the flags the off boxes pull the chair's centre
    plain = track(dets)
    assert not plain.partial.any()
    assert plain.center[int(np.flatnonzero(plain.label == "chair")[0]), 1] > 1.1


def test_a_lifted_track_is_placed_at_the_median_of_its_boxes_not_dragged_by_one() -> None:
    """Lifted boxes (``partial`` given) now and then land on the surface behind: the track's
    centre is the weighted median of its detections' centres; 3-D boxes keep the mean."""
    rows: list[Row] = [(f, "bowl", (2.0 + 0.01 * (f % 3), 1.0, 0.5), CUP) for f in range(6)]
    rows.append((6, "bowl", (2.1, 1.0, 0.5), CUP))  # on the table behind, within the gate
    box3d = _dets(rows)
    lifted = replace(box3d, partial=np.zeros(len(rows), bool))
    median = track(lifted)
    mean = track(box3d)
    assert len(median) == len(mean) == 1
    np.testing.assert_allclose(median.center[0], (2.01, 1.0, 0.5))
    np.testing.assert_allclose(mean.center[0], np.mean([r[2] for r in rows], axis=0))


def test_seen_together_is_a_shared_frame() -> None:
    """Session objects 0 and 1 share frame 2; 0 and 2 never meet; -1 is no object."""
    from app.domain.tracking import seen_together

    detection_track = np.array([0, 0, 1, 1, 2, -1])
    frame = np.array([1, 2, 2, 3, 4, 1])
    a, b = np.array([0, 1, 0, 2, -1, 0]), np.array([1, 0, 2, 0, 0, -1])
    assert seen_together(detection_track, frame, a, b).tolist() == [
        True, True, False, False, False, False]
    assert seen_together(np.array([-1]), np.array([0]), np.array([0]),
                         np.array([0])).tolist() == [False]
    # -1 (no object) does not wrap to the last session object, which shares frame 1
    # with object 0; indices past the last object are never seen together either
    last = np.array([0, 1, 2])
    assert seen_together(last, np.array([1, 5, 1]), np.array([0, -1, 0, 7]),
                         np.array([-1, 0, 2, 0])).tolist() == [False, False, True, False]
