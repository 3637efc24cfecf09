"""Geometry helpers: camera rotations, quaternions, occlusion tests."""

from __future__ import annotations

import math

import numpy as np

from app.simulator.geometry import (
    camera_rotation,
    matrix_from_quat,
    quat_from_matrix,
    segments_blocked,
)


def test_camera_axes_follow_the_optical_convention() -> None:
    rot = camera_rotation(0.0, 0.0)
    assert np.allclose(rot[:, 2], [1, 0, 0])
    assert np.allclose(rot[:, 0], [0, -1, 0])
    assert np.allclose(rot[:, 1], [0, 0, -1])
    down = camera_rotation(math.pi / 2, math.radians(20))
    assert down[2, 2] < 0 and abs(np.linalg.det(down) - 1) < 1e-9


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        rot = camera_rotation(float(rng.uniform(-3, 3)), float(rng.uniform(0, 0.5)))
        quat = quat_from_matrix(rot)
        assert abs(np.linalg.norm(quat) - 1) < 1e-12
        assert np.allclose(matrix_from_quat(quat), rot)


def test_segments_blocked() -> None:
    centers = np.array([[1.0, 0.0, 0.5]])
    half = np.array([[0.1, 0.5, 0.5]])
    yaw = np.array([0.0])
    starts = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.5]])
    ends = np.array([[2.0, 0.0, 0.5], [0.5, 0.0, 0.5], [2.0, 2.0, 0.5]])
    assert segments_blocked(starts, ends, centers, half, yaw)[:, 0].tolist() == [
        True, False, False]
    rotated = segments_blocked(starts[:1], np.array([[2.0, 0.0, 0.5]]), centers,
                               np.array([[0.5, 0.01, 0.5]]), np.array([math.pi / 2]))
    assert rotated[0, 0]
