"""find_changes on synthetic table scenes: new, missing, moved, and what is rejected."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.geometry.candidates import ChangeParams, find_changes
from tests.geometry.clouds import box as _box
from tests.geometry.clouds import grid

TABLE_Z = 0.75
RNG_SEED = 7


def box(centre: tuple[float, float], size: tuple[float, float, float],
        z0: float = TABLE_Z) -> NDArray[np.float64]:
    """A box standing on the table (``clouds.box``)."""
    return _box(centre, size, z0)


def cylinder(centre: tuple[float, float], radius: float, height: float) -> NDArray[np.float64]:
    """Points about 1 cm apart on the side and the top of a standing cylinder."""
    angles = np.linspace(0, 2 * np.pi, int(2 * np.pi * radius / 0.01), endpoint=False)
    aa, zz = np.meshgrid(angles, np.arange(0.0, height + 1e-9, 0.01), indexing="ij")
    side = np.column_stack([radius * np.cos(aa.ravel()), radius * np.sin(aa.ravel()), zz.ravel()])
    disk = grid((-radius, radius), (-radius, radius), height)
    disk = disk[np.hypot(disk[:, 0], disk[:, 1]) < radius]
    return np.vstack([side, disk]) + np.array([centre[0], centre[1], TABLE_Z])


@dataclass(frozen=True)
class Cloud:
    """A stand-in for a reconstruction, observed inside the box [lo, hi]."""

    points: NDArray[np.float64]
    lo: tuple[float, float, float] = (-2.0, -2.0, -1.0)
    hi: tuple[float, float, float] = (2.0, 2.0, 3.0)

    @property
    def normals(self) -> NDArray[np.float64]:
        return np.tile([0.0, 0.0, 1.0], (len(self.points), 1))

    def is_observed(self, xyz: NDArray[np.floating]) -> NDArray[np.bool_]:
        return np.all((xyz >= self.lo) & (xyz <= self.hi), axis=1)


def room(*objects: NDArray[np.float64], resample: bool = False) -> NDArray[np.float64]:
    """A floor and a table with ``objects`` on it; the table under each object is hidden.

    ``resample`` moves the sampling grid by a few millimetres and adds 1 mm noise, as a
    second reconstruction of the same room would.
    """
    floor = grid((-1.0, 1.0), (-1.0, 1.0), 0.0)
    floor = floor[~np.all(np.abs(floor[:, :2]) < [0.8, 0.4], axis=1)]
    table = grid((-0.8, 0.8), (-0.4, 0.4), TABLE_Z)
    for obj in objects:
        lo, hi = obj[:, :2].min(axis=0), obj[:, :2].max(axis=0)
        table = table[~np.all((table[:, :2] > lo) & (table[:, :2] < hi), axis=1)]
    points = np.vstack([floor, table, *objects])
    if resample:
        rng = np.random.default_rng(RNG_SEED)
        points = points + np.array([0.004, 0.003, 0.0]) + rng.normal(0, 0.001, points.shape)
    return points


CRACKER = ((0.15, 0.07, 0.21), (-0.5, 0.1))


def test_identical_clouds_give_no_candidates() -> None:
    cloud = Cloud(room(box(CRACKER[1], CRACKER[0])))
    result = find_changes(cloud, cloud)
    assert result.new == [] and result.missing == [] and result.moves == []
    assert (result.rejected.small, result.rejected.planar, result.rejected.static) == (0, 0, 0)


def test_a_resampled_room_gives_no_change() -> None:
    reference = Cloud(room(box(CRACKER[1], CRACKER[0])))
    session = Cloud(room(box(CRACKER[1], CRACKER[0]), resample=True))
    result = find_changes(session, reference)
    assert result.new == [] and result.missing == []


def test_an_object_added_on_the_table_is_one_new_cluster() -> None:
    size, at = CRACKER
    session = Cloud(room(box(at, size), resample=True))
    result = find_changes(session, Cloud(room()))
    assert len(result.new) == 1 and result.missing == []
    found = result.new[0]
    assert np.allclose(found.centroid[:2], at, atol=0.02)
    assert np.allclose(found.size, size, atol=0.02)
    assert found.support_height is not None and abs(found.support_height - TABLE_Z) < 0.01
    assert result.new_overlaps[0] < 0.7


def test_an_object_removed_where_the_session_looked_is_missing() -> None:
    size, at = CRACKER
    result = find_changes(Cloud(room(resample=True)), Cloud(room(box(at, size))))
    assert result.new == [] and len(result.missing) == 1
    assert np.allclose(result.missing[0].centroid[:2], at, atol=0.02)
    assert np.allclose(result.missing[0].size, size, atol=0.02)


def test_an_object_removed_where_the_session_did_not_look_is_nothing() -> None:
    size, at = CRACKER
    blind = Cloud(room(resample=True), lo=(-0.2, -2.0, -1.0))
    result = find_changes(blind, Cloud(room(box(at, size))))
    assert result.new == [] and result.missing == []


def test_an_object_shifted_3_cm_is_verified_permanent() -> None:
    size, (x, y) = CRACKER
    reference = Cloud(room(box((x, y), size)))
    session = Cloud(room(box((x + 0.03, y), size), resample=True))
    result = find_changes(session, reference)
    assert result.new == [] and result.missing == []
    assert result.rejected.static >= 1


def test_an_upright_sheet_is_dropped_as_planar() -> None:
    sheet = grid((0.2, 0.45), (0.0, 0.3), 0.0)[:, [0, 2, 1]]
    sheet[:, 1] += 0.2
    sheet[:, 2] += TABLE_Z + 0.01
    result = find_changes(Cloud(room(sheet, resample=True)), Cloud(room()))
    assert result.new == [] and result.rejected.planar == 1


def test_noise_specks_are_dropped_as_small() -> None:
    rng = np.random.default_rng(3)
    specks = [rng.normal([x, 0.0, 1.2], 0.004, (12, 3)) for x in (-0.3, 0.0, 0.3)]
    result = find_changes(Cloud(room(*specks)), Cloud(room()))
    assert result.new == [] and result.rejected.small == 3


def test_an_object_moved_1_m_is_missing_new_and_one_move() -> None:
    size, (x, y) = CRACKER
    can = cylinder((0.0, -0.2), 0.035, 0.1)
    reference = Cloud(room(box((x, y), size)))
    session = Cloud(room(box((x + 1.0, y), size), can, resample=True))
    result = find_changes(session, reference)
    assert len(result.missing) == 1 and len(result.new) == 2
    moved = int(np.argmin([abs(c.centroid[0] - (x + 1.0)) for c in result.new]))
    assert len(result.moves) == 1
    i, j, distance = result.moves[0]
    assert (i, j) == (0, moved) and distance < ChangeParams().match_distance
