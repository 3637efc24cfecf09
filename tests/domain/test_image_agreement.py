"""Which map object a lifted detection's 2D box shows (``image_agreement``)."""

from __future__ import annotations

import numpy as np
import pytest

from app.domain.image_agreement import project, row_iou, shown_objects
from app.domain.lifting import project_boxes
from app.domain.observations import Detections, Frames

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
    assert _shown(_detection([1.9, 0.45, 0.55], None)) == [-1]
    assert _shown(_detection([1.9, 0.45, 0.55], np.full((1, 4), np.nan))) == [-1]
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
