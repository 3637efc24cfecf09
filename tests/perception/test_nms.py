"""Greedy and class-wise NMS (app/perception/nms.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.perception.nms import MATRIX_MAX, batched_nms, box_iou, nms


def _reference_nms(boxes: np.ndarray, scores: np.ndarray, threshold: float) -> list[int]:
    """Greedy NMS pair by pair, as the definition reads."""
    iou = box_iou(boxes, boxes)
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep: list[int] = []
    for i in order:
        if all(iou[i, k] <= threshold for k in keep):
            keep.append(i)
    return keep


def test_iou_of_known_boxes() -> None:
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 5, 5]])
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 1.0, 0.0, 0.25]])


def test_iou_of_empty_boxes_is_zero() -> None:
    degenerate = np.array([[3, 3, 3, 3]])
    assert box_iou(degenerate, degenerate)[0, 0] == 0.0


def test_nms_keeps_the_best_of_overlapping_boxes_and_distant_ones() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0.5, 0, 10.5, 10]])
    scores = np.array([0.8, 0.9, 0.7, 0.3])
    assert nms(boxes, scores, 0.5).tolist() == [1, 2]


def test_nms_threshold_is_exclusive() -> None:
    boxes = np.array([[0, 0, 10, 10], [5, 0, 15, 10]])  # IoU 1/3
    assert nms(boxes, np.array([0.9, 0.8]), 1 / 3).tolist() == [0, 1]
    assert nms(boxes, np.array([0.9, 0.8]), 0.33).tolist() == [0]


def test_nms_of_nothing() -> None:
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []
    assert batched_nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 0.5).tolist() == []


def test_nms_matches_the_pairwise_definition_on_random_boxes() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(1, 60))
        corner = rng.uniform(0, 100, (n, 2))
        boxes = np.concatenate([corner, corner + rng.uniform(1, 40, (n, 2))], axis=1)
        scores = rng.uniform(0, 1, n)
        threshold = float(rng.uniform(0.2, 0.7))
        assert nms(boxes, scores, threshold).tolist() == _reference_nms(boxes, scores,
                                                                        threshold)


def test_batched_nms_suppresses_within_a_class_only() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [-30, -30, -20, -20],
                      [-29, -29, -19, -19]])
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    classes = np.array([0, 0, 1, 1, 1])
    assert batched_nms(boxes, scores, classes, 0.5).tolist() == [0, 2, 3]


def test_batched_nms_equals_nms_per_class() -> None:
    rng = np.random.default_rng(11)
    corner = rng.uniform(-50, 200, (300, 2))
    boxes = np.concatenate([corner, corner + rng.uniform(1, 60, (300, 2))], axis=1)
    scores = rng.uniform(0, 1, 300)
    classes = rng.integers(0, 5, 300)
    kept = set(batched_nms(boxes, scores, classes, 0.45).tolist())
    expected: set[int] = set()
    for c in range(5):
        members = np.flatnonzero(classes == c)
        expected |= set(members[nms(boxes[members], scores[members], 0.45)].tolist())
    assert kept == expected


def test_mismatched_lengths_are_refused() -> None:
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        nms(np.zeros((2, 4)), np.zeros(1), 0.5)


def test_many_boxes_take_the_row_by_row_path_with_the_same_result() -> None:
    rng = np.random.default_rng(13)
    n = MATRIX_MAX + 200
    corner = rng.uniform(0, 2000, (n, 2))
    boxes = np.concatenate([corner, corner + rng.uniform(5, 120, (n, 2))], axis=1)
    scores = rng.uniform(0, 1, n)
    kept = nms(boxes, scores, 0.4)
    assert kept.tolist() == _reference_nms(boxes, scores, 0.4)
    first = nms(boxes[:MATRIX_MAX], scores[:MATRIX_MAX], 0.4)  # the matrix path
    assert first.tolist() == _reference_nms(boxes[:MATRIX_MAX], scores[:MATRIX_MAX], 0.4)
