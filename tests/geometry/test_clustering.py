"""Euclidean clusters, gravity-aligned boxes, small/planar filters and supporting planes."""

from __future__ import annotations

import numpy as np

from app.geometry.clustering import (
    Cluster,
    ClusterParams,
    euclidean_clusters,
    filter_clusters,
    gravity_aligned_box,
    is_planar,
    protrusions,
    rejection_reason,
    support_height_of,
    supporting_planes,
)
from tests.geometry.clouds import box, grid


def test_two_separate_blobs_are_two_clusters_largest_first() -> None:
    a = box((0.0, 0.0), (0.1, 0.1, 0.1), 0.0)
    b = box((0.5, 0.0), (0.05, 0.05, 0.05), 0.0)
    groups = euclidean_clusters(np.vstack([b, a]), eps=0.02)
    assert [len(g) for g in groups] == [len(a), len(b)]
    assert euclidean_clusters(np.zeros((0, 3)), 0.02) == []


def test_gravity_aligned_box_of_a_rotated_box() -> None:
    points = box((0.3, -0.2), (0.2, 0.1, 0.15), 0.75, yaw=0.4)
    centre, size, yaw = gravity_aligned_box(points)
    assert np.allclose(centre, [0.3, -0.2, 0.75 + 0.075], atol=0.005)
    assert np.allclose(size, [0.2, 0.1, 0.15], atol=0.005)
    assert abs(yaw - 0.4) < 0.02
    cluster = Cluster.from_points(points, support_height=0.75)
    assert cluster.support_height == 0.75
    assert "points" in repr(cluster)


def test_yaw_is_along_the_long_side_in_half_open_range() -> None:
    _, size, yaw = gravity_aligned_box(box((0.0, 0.0), (0.1, 0.3, 0.1), 0.0))
    assert size[0] > size[1]
    assert abs(abs(yaw) - np.pi / 2) < 0.02
    assert -np.pi / 2 < yaw <= np.pi / 2


def test_a_flat_sheet_is_planar_and_a_box_is_not() -> None:
    rng = np.random.default_rng(1)
    sheet = grid((0.0, 0.21), (0.0, 0.28), 0.8)
    sheet = sheet + rng.normal(0, 0.001, sheet.shape)
    assert is_planar(sheet, ClusterParams().planarity)
    assert not is_planar(box((0, 0), (0.1, 0.1, 0.1), 0.0), ClusterParams().planarity)
    assert rejection_reason(Cluster.from_points(sheet), ClusterParams()) == "planar"


def test_filter_drops_small_and_planar_clusters() -> None:
    rng = np.random.default_rng(2)
    speck = rng.normal([1.0, 1.0, 1.0], 0.003, (20, 3))
    tiny_dense = rng.uniform(0, 0.02, (80, 3))
    sheet = grid((0.0, 0.2), (0.0, 0.3), 0.0)[:, [0, 2, 1]]
    cup = box((0.0, 0.0), (0.08, 0.08, 0.1), 0.0)
    kept, counts = filter_clusters(
        [Cluster.from_points(p) for p in (speck, tiny_dense, sheet, cup)], ClusterParams()
    )
    assert len(kept) == 1
    assert np.allclose(kept[0].size, [0.08, 0.08, 0.1], atol=0.005)
    assert (counts.small, counts.planar) == (2, 1)


def test_supporting_planes_and_protrusions_on_a_table() -> None:
    floor = grid((-1.0, 1.0), (-1.0, 1.0), 0.0)
    table = grid((-0.4, 0.4), (-0.3, 0.3), 0.75)
    cup = box((0.1, 0.1), (0.08, 0.08, 0.12), 0.75)
    wall = grid((-1.0, 1.0), (0.0, 1.5), 1.0)[:, [0, 2, 1]]
    hidden = np.all(np.abs(table[:, :2] - [0.1, 0.1]) < 0.04, axis=1)
    points = np.vstack([floor, table[~hidden], cup, wall])
    planes = supporting_planes(points)
    heights = sorted(round(p.height, 3) for p in planes)
    assert heights == [0.0, 0.75]
    found = protrusions(points, planes)
    on_table = [(idx, h) for idx, h in found if h == max(heights)]
    assert len(on_table) == 1
    idx, _ = on_table[0]
    cluster = Cluster.from_points(points[idx], support_height=0.75)
    assert np.allclose(cluster.centroid[:2], [0.1, 0.1], atol=0.01)
    assert support_height_of(cup, planes) == max(p.height for p in planes)
    assert support_height_of(cup + np.array([5.0, 5.0, 0.0]), planes) is None
