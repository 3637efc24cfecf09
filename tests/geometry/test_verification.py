"""Local verification, seed 004 section III-B: plane alignment, x-y-yaw ICP, overlap."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from app.geometry.clustering import Cluster
from app.geometry.verification import VerificationParams, icp_xy_yaw, plane_offset, verify
from tests.geometry.clouds import box, grid

TABLE_Z = 0.75
TABLE = grid((-0.5, 0.5), (-0.4, 0.4), TABLE_Z)


def scene(obj: NDArray[np.float64], table_z: float = TABLE_Z) -> NDArray[np.float64]:
    return np.vstack([TABLE + np.array([0.0, 0.0, table_z - TABLE_Z]), obj])


def test_restricted_icp_recovers_a_shift_and_a_yaw() -> None:
    target = box((0.0, 0.0), (0.2, 0.1, 0.15), TABLE_Z)
    source = box((0.03, -0.02), (0.2, 0.1, 0.15), TABLE_Z, yaw=0.15)
    moved, dx, dy, dyaw = icp_xy_yaw(source, target, 0.15, VerificationParams())
    assert abs(dx + 0.03) < 0.01 and abs(dy - 0.02) < 0.01  # within the 1 cm sampling
    assert abs(dyaw + 0.15) < 0.02
    assert np.allclose(moved[:, 2], source[:, 2])


def test_plane_offset_is_the_vertical_shift_between_supports() -> None:
    current = scene(np.zeros((0, 3)), table_z=0.76)
    dz, height = plane_offset(current, TABLE, 0.76, VerificationParams()) or (None, None)
    assert dz is not None and abs(dz + 0.01) < 1e-6
    assert abs(height - TABLE_Z) < 1e-6
    raised = TABLE + np.array([0.0, 0.0, 0.3])
    assert plane_offset(current, raised, 0.76, VerificationParams()) is None


def test_an_object_shifted_3_cm_and_turned_is_permanent() -> None:
    reference = scene(box((0.0, 0.0), (0.15, 0.08, 0.2), TABLE_Z))
    moved_obj = box((0.03, 0.01), (0.15, 0.08, 0.2), 0.758, yaw=0.1)
    current = scene(moved_obj, table_z=0.758)
    cluster = Cluster.from_points(moved_obj[moved_obj[:, 2] > 0.77], support_height=0.758)
    result = verify(cluster, current, reference)
    assert result.static and result.overlap > 0.7
    assert abs(result.dz + 0.008) < 0.002
    assert abs(result.dx + 0.03) < 0.01 and abs(result.dyaw + 0.1) < 0.03


def test_a_new_object_on_a_bare_table_is_not_permanent() -> None:
    obj = box((0.0, 0.0), (0.15, 0.08, 0.2), TABLE_Z)
    cluster = Cluster.from_points(obj[obj[:, 2] > 0.76], support_height=TABLE_Z)
    result = verify(cluster, scene(obj), TABLE)
    assert not result.static and result.overlap < 0.2


def test_a_different_object_in_the_crop_is_not_taken_for_it() -> None:
    reference = scene(box((0.0, 0.0), (0.06, 0.06, 0.06), TABLE_Z))
    obj = box((0.0, 0.0), (0.2, 0.12, 0.25), TABLE_Z)
    cluster = Cluster.from_points(obj[obj[:, 2] > 0.76], support_height=TABLE_Z)
    assert not verify(cluster, scene(obj), reference).static


def test_nothing_in_the_reference_crop_is_a_change() -> None:
    obj = box((2.0, 2.0), (0.1, 0.1, 0.1), TABLE_Z)
    result = verify(Cluster.from_points(obj), obj, TABLE)
    assert result.overlap == 0.0 and not result.static and result.reference_points == 0


def test_without_a_support_the_object_alone_is_aligned() -> None:
    reference = box((0.0, 0.0), (0.15, 0.08, 0.2), TABLE_Z)
    moved_obj = box((0.02, 0.0), (0.15, 0.08, 0.2), TABLE_Z)
    result = verify(Cluster.from_points(moved_obj), moved_obj, reference)
    assert result.static and result.dz == 0.0
