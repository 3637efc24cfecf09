"""Naming a place by the nearest large static object."""

from __future__ import annotations

import numpy as np

from app.domain.landmarks import NONE, landmark_rows, nearest


def test_only_large_static_present_objects_are_landmarks() -> None:
    p = np.array([0.9, 0.9, 0.3, 0.8])
    size = np.array([[2.0, 0.9, 0.5], [0.1, 0.1, 0.1], [2.0, 1.0, 0.4], [0.4, 0.6, 0.8]])
    present = np.array([True, True, True, False])
    assert landmark_rows(p, size, present).tolist() == [0]
    assert landmark_rows(np.zeros(0), np.zeros((0, 3)), np.zeros(0, bool)).tolist() == []


def test_nearest_landmark_of_another_label_within_range() -> None:
    marks = np.array([[0.0, 0.0, 0.4], [5.0, 0.0, 0.4], [1.0, 0.0, 0.5]])
    mark_labels = np.array(["bed", "couch", "chair"])
    places = np.array([[0.2, 0.1, 1.5], [4.0, 0.0, 0.8], [20.0, 0.0, 0.8], [1.1, 0.0, 0.5]])
    labels = np.array(["handbag", "remote", "cup", "chair"])
    found = nearest(places, labels, marks, mark_labels)
    # height does not count; a chair is not named after itself; too far is no name
    assert found.tolist() == [0, 1, NONE, 0]


def test_no_landmarks_no_names() -> None:
    assert nearest(np.ones((2, 3)), np.array(["a", "b"]), np.zeros((0, 3)),
                   np.zeros(0, dtype=str)).tolist() == [NONE, NONE]
