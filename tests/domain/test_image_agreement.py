"""Which map object a lifted detection's 2D box shows (``image_agreement``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.domain.image_agreement import (
    NO_IMAGE,
    best_fits,
    glimpsed,
    most_shown,
    own_fit,
    project,
    row_iou,
    shown_objects,
    shown_share,
)
from app.domain.lifting import project_boxes
from app.domain.observations import Detections, Frames, Glimpses

from .factories import CAMERA, look_at

INTRINSICS = np.array([[CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy]])
IMAGE = np.array([[CAMERA.width, CAMERA.height]], np.float64)
EYE = look_at((0.0, 0.0, 1.0), (2.0, 0.0, 0.5))
BOWLS = np.array([[2.0, 0.0, 0.5], [2.0, 0.55, 0.5]])
BOWL_SIZE = np.array([[0.15, 0.15, 0.07]] * 2)


def _image_of(center: list[float], size: list[float]) -> tuple[np.ndarray, np.ndarray]:
    return project(np.array([center]), np.array([size]), np.zeros(1), EYE[None], INTRINSICS,
                   IMAGE)


def test_a_box_in_view_projects_as_the_lifting_projects_it_and_is_clipped_to_the_image(
) -> None:
    boxes, ahead = _image_of([2.0, 0.0, 0.5], [0.3, 0.3, 0.2])
    expected = project_boxes(np.array([[2.0, 0.0, 0.5]]), np.array([[0.3, 0.3, 0.2]]),
                             np.zeros(1), CAMERA, EYE)
    np.testing.assert_allclose(boxes[0], expected[0])
    assert ahead.tolist() == [True]
    # a couch reaching out of the image is clipped to it, as a detector's box is
    couch, _ = _image_of([1.0, 0.0, 0.4], [0.9, 4.0, 0.8])
    assert couch[0, 0] == 0.0 and couch[0, 2] == CAMERA.width
    # behind the camera: not ahead
    _, behind = _image_of([-2.0, 0.0, 0.5], [0.3, 0.3, 0.2])
    assert behind.tolist() == [False]


def test_row_iou() -> None:
    a = np.array([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 0.0, 0.0]])
    b = np.array([[5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0], [0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(row_iou(a, b), [50.0 / 150.0, 0.0, 0.0])
    assert row_iou(np.full((1, 4), np.nan), a[:1]).tolist() == [0.0]


def _detection(lifted_at: list[float], bbox: np.ndarray | None, label: str = "bowl"
               ) -> Detections:
    return Detections(frame=np.zeros(1, np.int64), label=np.array([label]),
                      confidence=np.array([0.8]), center=np.array([lifted_at]),
                      size=BOWL_SIZE[:1], yaw=np.zeros(1), partial=np.zeros(1, bool),
                      bbox=bbox)


def _shown(det: Detections, min_iou: float = 0.1) -> list[int]:
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    return shown_objects(det, frames, (CAMERA,), np.array(["bowl", "bowl"]), BOWLS,
                         BOWL_SIZE, np.zeros(2), np.ones(2, bool), 1.0, min_iou).tolist()


def test_a_detection_lifted_towards_a_neighbour_still_shows_its_own_object() -> None:
    """The first bowl's 2D box, lifted 0.4 m off (nearer the second bowl than the
    first): its image is the first bowl's, so it shows the first bowl."""
    bbox = project_boxes(BOWLS[:1], BOWL_SIZE[:1], np.zeros(1), CAMERA, EYE)
    assert _shown(_detection([1.9, 0.45, 0.55], bbox)) == [0]
    # the second bowl's image shows the second
    other = project_boxes(BOWLS[1:], BOWL_SIZE[1:], np.zeros(1), CAMERA, EYE)
    assert _shown(_detection([1.9, 0.45, 0.55], other)) == [1]
    # no 2D box, another label, nothing within reach, or too little overlap: nothing
    assert _shown(_detection([1.9, 0.45, 0.55], None)) == [NO_IMAGE]
    assert _shown(_detection([1.9, 0.45, 0.55], np.full((1, 4), np.nan))) == [NO_IMAGE]
    assert _shown(_detection([1.9, 0.45, 0.55], bbox, "cup")) == [-1]
    assert _shown(_detection([4.0, 0.45, 0.55], bbox)) == [-1]
    shifted = bbox + np.array([[8.0, 0.0, 8.0, 0.0]])
    assert _shown(_detection([1.9, 0.45, 0.55], shifted), min_iou=0.9) == [-1]


def test_pairs_projected_a_block_at_a_time_give_the_same_answer(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import app.domain.image_agreement as image_agreement

    boxes = project_boxes(BOWLS, BOWL_SIZE, np.zeros(2), CAMERA, EYE)
    det = Detections(frame=np.zeros(2, np.int64), label=np.array(["bowl", "bowl"]),
                     confidence=np.full(2, 0.8),
                     center=np.array([[1.9, 0.45, 0.55], [2.0, 0.3, 0.5]]),
                     size=BOWL_SIZE, yaw=np.zeros(2), partial=np.zeros(2, bool),
                     bbox=boxes[::-1].copy())
    whole = _shown(det)
    monkeypatch.setattr(image_agreement, "_BLOCK", 1)
    assert _shown(det) == whole == [1, 0]


def test_of_two_overlapping_objects_the_one_overlapping_most_is_shown() -> None:
    """Two bowls 0.1 m apart both overlap the 2D box: the one whose image is the box."""
    bowls = np.array([[2.0, 0.0, 0.5], [2.0, 0.1, 0.5]])
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    for k in (0, 1):
        bbox = project_boxes(bowls[k:k + 1], BOWL_SIZE[:1], np.zeros(1), CAMERA, EYE)
        shown = shown_objects(_detection([2.0, 0.05, 0.5], bbox), frames, (CAMERA,),
                              np.array(["bowl", "bowl"]), bowls, BOWL_SIZE, np.zeros(2),
                              np.ones(2, bool), 1.0, 0.1)
        assert shown.tolist() == [k]


def test_an_object_whose_centre_is_behind_the_camera_is_not_shown() -> None:
    """A long box around the camera, its centre 0.3 m behind it and its front end 1.5 m
    ahead, projects over most of the image; a 2D box there does not show it (the robot
    stands in it, or it is behind)."""
    center, size = np.array([[-0.3, 0.0, 0.6]]), np.array([[3.6, 1.0, 0.8]])
    image, ahead = project(center, size, np.zeros(1), EYE[None], INTRINSICS, IMAGE)
    assert ahead.tolist() == [False] and row_iou(image, image).tolist() == [1.0]
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    shown = shown_objects(_detection([0.5, 0.0, 0.6], image), frames, (CAMERA,),
                          np.array(["bowl"]), center, size, np.zeros(1), np.ones(1, bool),
                          1.0, 0.1)
    assert shown.tolist() == [-1]


def test_the_reach_counts_from_the_objects_box_not_its_centre() -> None:
    """The end of a 3 m couch, lifted at 1.3 m from the couch's centre, shows the couch
    (within 1 m reach of its box); a cushion-sized box as far away does not reach."""
    couch = np.array([[3.0, 0.0, 0.4]])
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    for size, shown_as in (((0.9, 3.0, 0.8), 0), ((0.3, 0.3, 0.3), -1)):
        sizes = np.array([size])
        bbox = project_boxes(couch, sizes, np.zeros(1), CAMERA, EYE)
        det = replace(_detection([3.0, 1.3, 0.4], bbox, "couch"), size=sizes)
        shown = shown_objects(det, frames, (CAMERA,), np.array(["couch"]), couch, sizes,
                              np.zeros(1), np.ones(1, bool), 1.0, 0.1)
        assert shown.tolist() == [shown_as]


def test_the_share_a_session_object_shows_counts_its_detections_with_a_2d_box() -> None:
    """Session object 0: detections showing map objects 3, 3, 5 and one without a 2D box;
    session object 1: one without a 2D box only; session object 2: one showing nothing."""
    detection_track = np.array([0, 0, 0, 0, 1, 2, -1])
    shows = np.array([3, 3, 5, NO_IMAGE, NO_IMAGE, -1, 3])
    share = shown_share(detection_track, shows, 3, 6, np.array([0, 0, 0, 1, 2]),
                        np.array([3, 5, 4, 3, 3]))
    np.testing.assert_allclose(share, [2 / 3, 1 / 3, 0.0, 1.0, 0.0])
    shown, most = most_shown(detection_track, shows, 3, 6)
    assert shown.tolist() == [3, -1, -1]
    np.testing.assert_allclose(most, [2 / 3, 0.0, 0.0])
    # one 2D box among three detections does not speak for the session object
    mixed_track, mixed = np.array([0, 0, 0]), np.array([3, NO_IMAGE, NO_IMAGE])
    assert shown_share(mixed_track, mixed, 1, 6, np.array([0]), np.array([5])).tolist() == [
        1.0]
    shown, most = most_shown(mixed_track, mixed, 1, 6)
    assert most.tolist() == [0.0]


def test_a_glimpse_shows_the_box_in_view_of_its_label_whose_image_covers_it_most() -> None:
    """Two bowls and a cup at the second bowl's place in view of frame 0, only the first
    bowl in view of frame 1: the second bowl's glimpse in frame 0 shows that bowl, not its
    neighbour nor the cup at the same pixels; the same glimpse in frame 1 shows nothing,
    and a box covering too little of the bowl's image shows nothing."""
    centers = np.array([*BOWLS, BOWLS[1]])
    sizes = np.array([*BOWL_SIZE, BOWL_SIZE[0]])
    labels = np.array(["bowl", "bowl", "cup"])
    frames = Frames(np.zeros(2), np.zeros(2, np.int64), np.stack([EYE, EYE]))
    image = project_boxes(centers[1:2], sizes[1:2], np.zeros(1), CAMERA, EYE)[0]
    sliver = [image[0], image[1], image[0] + 0.2 * (image[2] - image[0]), image[3]]
    glimpses = Glimpses(frame=np.array([0, 1, 0]), label=np.array(["bowl"] * 3),
                        confidence=np.full(3, 0.6), bbox=np.array([image, image, sliver]))
    view_frame, view_row = np.array([0, 1, 0, 0]), np.array([0, 0, 1, 2])
    shown = glimpsed(glimpses, frames, (CAMERA,), view_frame, view_row, labels, centers,
                     sizes, np.zeros(3), 0.35)
    assert shown.tolist() == [1, -1, -1]
    assert glimpsed(glimpses, frames, (CAMERA,), np.zeros(0, np.int64),
                    np.zeros(0, np.int64), labels, centers, sizes, np.zeros(3),
                    0.35).tolist() == [-1, -1, -1]


def test_a_lifted_box_fits_its_own_2d_box_unless_it_was_lifted_off_it() -> None:
    """A bowl's box projected into its frame is its 2D box (fit 1); the same box lifted
    at twice the distance (the depth in its 2D box was of the wall behind) images about
    a quarter of it; a detection without a 2D box has no fit."""
    bbox = project_boxes(BOWLS[:1], BOWL_SIZE[:1], np.zeros(1), CAMERA, EYE)
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    behind = EYE[:3, 3] + 2.0 * (BOWLS[0] - EYE[:3, 3])
    det = Detections(frame=np.zeros(3, np.int64), label=np.array(["bowl"] * 3),
                     confidence=np.full(3, 0.9), center=np.array([BOWLS[0], behind, BOWLS[0]]),
                     size=np.array([BOWL_SIZE[0]] * 3), yaw=np.zeros(3),
                     partial=np.zeros(3, bool),
                     bbox=np.array([bbox[0], bbox[0], [np.nan] * 4]))
    fit = own_fit(det, frames, (CAMERA,))
    assert fit[0] == pytest.approx(1.0)
    assert fit[1] < 0.35
    assert np.isnan(fit[2])


def test_best_fits_picks_the_place_whose_image_is_the_2d_box_of_each_session_object(
) -> None:
    """A couch running out of the image on the left and a bowl, each with three
    candidate centres: the couch's true centre, not the one 0.4 m into the image (its
    inner end would image beyond the 2D box) nor 0.4 m out (its inner end short of it);
    the bowl's own centre, not one aside."""
    couch, couch_size = np.array([2.0, 1.2, 0.4]), np.array([0.9, 2.0, 0.8])
    centers = np.array([BOWLS[0], couch])
    sizes = np.stack([BOWL_SIZE[0], couch_size])
    bbox, _ = project(centers, sizes, np.zeros(2), np.stack([EYE, EYE]),
                      np.repeat(INTRINSICS, 2, axis=0), np.repeat(IMAGE, 2, axis=0))
    assert bbox[1, 0] == 0.0 < bbox[1, 2] < CAMERA.width  # cut by the left border
    det = Detections(frame=np.zeros(2, np.int64), label=np.array(["bowl", "couch"]),
                     confidence=np.full(2, 0.8), center=centers, size=sizes,
                     yaw=np.zeros(2), partial=np.array([False, True]), bbox=bbox)
    frames = Frames(np.zeros(1), np.zeros(1, np.int64), EYE[None])
    aside = np.array([0.0, 0.4, 0.0])
    candidates = np.stack([[BOWLS[0] + aside, BOWLS[0], BOWLS[0] - aside],
                           [couch - aside, couch, couch + aside]])
    # session objects 3 (the bowl's detection) and 5 (the couch's), in the order 5, 3
    track = np.array([3, 5])
    best = best_fits(det, frames, (CAMERA,), track, np.array([5, 3]), candidates[::-1],
                     sizes[::-1], np.zeros(2))
    assert best.tolist() == [1, 1]
    # without 2D boxes, the first candidate
    assert best_fits(replace(det, bbox=None), frames, (CAMERA,), track, np.array([5, 3]),
                     candidates[::-1], sizes[::-1], np.zeros(2)).tolist() == [0, 0]


def test_glimpses_joined_a_block_at_a_time_give_the_same_answer(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The glimpse-row pairs are built a block of glimpses at a time (bounded memory):
    with a block of one pair, the same rows are shown."""
    from app.domain import image_agreement

    frames = Frames(np.zeros(2), np.zeros(2, np.int64), np.stack([EYE, EYE]))
    images = project_boxes(BOWLS, BOWL_SIZE, np.zeros(2), CAMERA, EYE)
    glimpses = Glimpses(frame=np.array([0, 0, 1, 1]), label=np.array(["bowl"] * 4),
                        confidence=np.full(4, 0.6), bbox=np.array([*images, *images]))
    view_frame, view_row = np.array([1, 0, 1, 0]), np.array([0, 0, 1, 1])

    def shown() -> list[int]:
        return glimpsed(glimpses, frames, (CAMERA,), view_frame, view_row,
                        np.array(["bowl", "bowl"]), BOWLS, BOWL_SIZE, np.zeros(2),
                        0.35).tolist()

    whole = shown()
    monkeypatch.setattr(image_agreement, "_BLOCK", 1)
    assert shown() == whole == [0, 1, 0, 1]
