"""Registration of a session's reconstruction to a reference: a known drift is
recovered, poor input is refused with a reason, and the real kitchen's halves agree."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from app.domain.observations import Camera
from app.geometry.reconstruction import (
    DepthFrame,
    Reconstruction,
    ReconstructionParams,
    cell_centers,
    empty_reconstruction,
    reconstruct,
)
from app.geometry.registration import (
    Registration,
    RegistrationParams,
    register,
    rotation_angle,
    transformed,
)
from app.geometry.room import Room, default_room, patrol_poses, render_depth
from tests.geometry.test_reconstruction import kitchen_half

CAMERA = Camera(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)


def drift(dx: float, dy: float, yaw_degrees: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(yaw_degrees)), np.sin(np.deg2rad(yaw_degrees))
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = [dx, dy, 0.0]
    return out


def patrol(room: Room, n: int, phase: float) -> Iterator[DepthFrame]:
    scene = room.scene()
    for pose in patrol_poses(n, room, phase=phase):
        yield DepthFrame(render_depth(scene, CAMERA, pose), CAMERA.fx, CAMERA.fy, CAMERA.cx,
                         CAMERA.cy, pose)


@pytest.fixture(scope="module")
def room_patrols() -> tuple[Reconstruction, Reconstruction]:
    """Two patrols of the same room, started at different places (session, reference)."""
    room = default_room()
    params = ReconstructionParams(voxel_size=0.03)
    return (reconstruct(patrol(room, 30, 0.0), params),
            reconstruct(patrol(room, 30, 0.4), params))


def test_a_known_drift_is_recovered(room_patrols: tuple[Reconstruction, Reconstruction]
                                    ) -> None:
    session, reference = room_patrols
    truth = drift(0.05, -0.03, 2.0)
    result = register(transformed(session, truth), reference)
    assert result.ok, result.reason
    assert result.reason is None and result.fitness > 0.9 and result.rmse < 0.01
    residual = result.transform @ truth
    assert np.linalg.norm(residual[:3, 3]) < 0.01
    assert rotation_angle(residual) < np.deg2rad(0.2)


def test_aligned_patrols_need_no_correction(
    room_patrols: tuple[Reconstruction, Reconstruction],
) -> None:
    result = register(*room_patrols)
    assert result.ok and np.linalg.norm(result.transform[:3, 3]) < 0.005


@pytest.mark.parametrize("session", [
    empty_reconstruction(),
    Reconstruction(np.zeros((12, 3), np.float32), np.zeros((12, 3), np.float32), 0.05,
                   np.zeros(0, np.int64), np.zeros(0, np.int64), 1),
])
def test_empty_or_tiny_clouds_are_refused(
    session: Reconstruction, room_patrols: tuple[Reconstruction, Reconstruction],
) -> None:
    for result in (register(session, room_patrols[1]), register(room_patrols[0], session)):
        assert_refused(result, "too few")


def test_clouds_without_overlap_are_refused(
    room_patrols: tuple[Reconstruction, Reconstruction],
) -> None:
    session, reference = room_patrols
    result = register(transformed(session, drift(20.0, 0.0, 0.0)), reference)
    assert_refused(result, "fitness")
    assert result.fitness < 0.5


def test_an_implausibly_large_correction_is_refused(
    room_patrols: tuple[Reconstruction, Reconstruction],
) -> None:
    session, reference = room_patrols
    strict = RegistrationParams(max_translation=0.02)
    assert_refused(register(transformed(session, drift(0.05, 0.0, 0.0)), reference, strict),
                   "correction")
    strict = RegistrationParams(max_rotation=np.deg2rad(1.0))
    assert_refused(register(transformed(session, drift(0.0, 0.0, 2.0)), reference, strict),
                   "rad")


def test_transformed_moves_points_normals_and_cells(
    room_patrols: tuple[Reconstruction, Reconstruction],
) -> None:
    session = room_patrols[0]
    truth = drift(0.5, -0.25, 90.0)
    moved = transformed(session, truth)
    np.testing.assert_allclose(moved.points, session.points @ truth[:3, :3].T.astype(np.float32)
                               + truth[:3, 3].astype(np.float32), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(moved.normals, axis=1),
                               np.linalg.norm(session.normals, axis=1), atol=1e-5)
    # a quarter turn and a whole-cell shift map cells onto cells exactly
    assert moved.observed.size == session.observed.size
    assert moved.occupied.size == session.occupied.size
    centres = cell_centers(session.observed, session.observed_cell)
    assert moved.is_observed(centres @ truth[:3, :3].T + truth[:3, 3]).all()
    assert not moved.is_observed(centres).all()


def test_kitchen_halves_register_with_a_small_correction() -> None:
    even, odd = kitchen_half(0), kitchen_half(1)
    result = register(odd, even)
    assert result.ok, result.reason
    assert result.fitness > 0.9 and result.rmse < 0.02
    assert np.linalg.norm(result.transform[:3, 3]) < 0.02
    assert rotation_angle(result.transform) < np.deg2rad(1.0)


def assert_refused(result: Registration, reason: str) -> None:
    assert not result.ok
    assert result.reason is not None and reason in result.reason
    np.testing.assert_array_equal(result.transform, np.eye(4))
