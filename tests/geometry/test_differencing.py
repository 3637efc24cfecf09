"""Global differencing, seed 004 eq. 1, restricted to the space the other session saw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from app.geometry.differencing import difference, symmetric_difference, unmatched


@dataclass(frozen=True)
class Cloud:
    """A stand-in for a reconstruction: observed inside the box [lo, hi]."""

    points: NDArray[np.float64]
    lo: tuple[float, float, float] = (-10.0, -10.0, -10.0)
    hi: tuple[float, float, float] = (10.0, 10.0, 10.0)

    @property
    def normals(self) -> NDArray[np.float64]:
        return np.tile([0.0, 0.0, 1.0], (len(self.points), 1))

    def is_observed(self, xyz: NDArray[np.floating]) -> NDArray[np.bool_]:
        return np.all((xyz >= self.lo) & (xyz <= self.hi), axis=1)


def grid(x: tuple[float, float], y: tuple[float, float], z: float) -> NDArray[np.float64]:
    xs, ys = np.meshgrid(np.arange(*x, 0.01), np.arange(*y, 0.01), indexing="ij")
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])


TABLE = grid((0.0, 1.0), (0.0, 0.5), 0.75)
CUBE_TOP = grid((0.4, 0.5), (0.2, 0.3), 0.85)


def test_unmatched_is_eq_1() -> None:
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.013], [0.0, 0.0, 0.015]])
    assert unmatched(points, np.zeros((1, 3)), 0.014).tolist() == [False, False, True]
    assert unmatched(points, np.zeros((0, 3)), 0.014).all()
    assert unmatched(np.zeros((0, 3)), points, 0.014).shape == (0,)


def test_identical_clouds_have_no_difference() -> None:
    cloud = Cloud(TABLE)
    assert not difference(cloud, cloud, 0.014).any()


def test_a_shifted_resampling_within_d_has_no_difference() -> None:
    rng = np.random.default_rng(0)
    resampled = TABLE + np.array([0.004, 0.003, 0.0]) + rng.normal(0, 0.001, TABLE.shape)
    assert not difference(Cloud(resampled), Cloud(TABLE), 0.014).any()


def test_added_geometry_is_new_and_removed_is_missing() -> None:
    session = Cloud(np.vstack([TABLE, CUBE_TOP]))
    reference = Cloud(TABLE)
    new, missing = symmetric_difference(session, reference, 0.014)
    assert new.sum() == len(CUBE_TOP)
    assert np.allclose(session.points[new], CUBE_TOP)
    assert not missing.any()
    missing_back = difference(session, Cloud(TABLE), 0.014)
    assert missing_back.sum() == len(CUBE_TOP)


def test_a_removal_counts_only_where_the_other_session_observed() -> None:
    reference = Cloud(np.vstack([TABLE, CUBE_TOP]))
    seen = Cloud(TABLE)
    unseen = Cloud(TABLE, lo=(0.0, 0.0, 0.0), hi=(0.3, 0.5, 1.0))
    assert difference(reference, seen, 0.014).sum() == len(CUBE_TOP)
    assert not difference(reference, unseen, 0.014).any()


def test_partly_observed_place_keeps_only_the_observed_points() -> None:
    reference = Cloud(np.vstack([TABLE, CUBE_TOP]))
    half = Cloud(TABLE, lo=(0.0, 0.0, 0.0), hi=(0.45, 0.5, 1.0))
    mask = difference(reference, half, 0.014)
    assert mask.any()
    assert np.all(reference.points[mask, 0] <= 0.45)


def test_d_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        difference(Cloud(TABLE), Cloud(TABLE), 0.0)
