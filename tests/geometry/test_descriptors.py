"""Shape descriptors for re-identification (seed 001 III-B) on views of real YCB meshes."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from app.domain.appearance import AppearanceModels, Sighting
from app.geometry.clustering import Cluster
from app.geometry.descriptors import DIMENSIONS, describe, match
from app.geometry.open3d_import import open3d
from tests.conftest import shared_data

OBJECTS = ("YcbCrackerBox", "YcbMustardBottle", "YcbTomatoSoupCan")


def ycb_view(name: str, yaw: float, shift: tuple[float, float] = (0.0, 0.0)) -> NDArray:
    """The side of a YCB mesh that a camera 1 m away, 30° up, at azimuth ``yaw`` sees."""
    o3d = open3d()
    path = shared_data("real", "ycb_meshes") / name / "textured_simple_reoriented.obj"
    mesh = o3d.io.read_triangle_mesh(str(path))
    points = np.asarray(mesh.sample_points_uniformly(20000).points)
    centre = points.mean(axis=0)
    camera = centre + np.array([np.cos(yaw) * 0.87, np.sin(yaw) * 0.87, 0.5])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, visible = cloud.hidden_point_removal(camera, 100.0)
    return points[np.asarray(visible)] + np.array([*shift, 0.0])


@pytest.fixture(scope="module")
def views() -> dict[str, list[NDArray[np.float64]]]:
    return {name: [describe(ycb_view(name, yaw)) for yaw in (0.0, 1.5)] for name in OBJECTS}


def test_descriptor_shape_and_cluster_input() -> None:
    points = ycb_view("YcbTomatoSoupCan", 0.0)
    desc = describe(Cluster.from_points(points))
    assert desc.shape == (DIMENSIONS,)
    moved = describe(points + np.array([1.03, 2.01, 0.0]))
    assert np.linalg.norm(desc - moved) < 0.05
    with pytest.raises(ValueError, match="at least 4"):
        describe(np.zeros((2, 3)))


def test_two_views_of_one_object_are_nearer_than_two_objects(
    views: dict[str, list[NDArray[np.float64]]],
) -> None:
    for a in OBJECTS:
        same = np.linalg.norm(views[a][0] - views[a][1])
        for b in OBJECTS:
            if b != a:
                assert same < np.linalg.norm(views[a][0] - views[b][1]), (a, b)


def test_match_pairs_each_missing_view_with_its_object(
    views: dict[str, list[NDArray[np.float64]]],
) -> None:
    missing = [views[name][0] for name in OBJECTS]
    new = [views[name][1] for name in reversed(OBJECTS)]
    pairs = match(missing, new, max_distance=0.8)
    assert [(i, j) for i, j, _ in pairs] == [(0, 2), (1, 1), (2, 0)]
    assert match(missing, new, max_distance=1e-3) == []
    assert match([], new, 1.0) == [] and match(missing, [], 1.0) == []


def test_a_new_side_is_recognised_once_seen(
    views: dict[str, list[NDArray[np.float64]]],
) -> None:
    """The service's appearance model (app.domain.appearance) of a real YCB box: its back,
    unlike the front seen so far, matches once that view has been added."""
    number = np.array([1])

    def seen(*shown: NDArray[np.float64]) -> Sighting:
        return Sighting(1, "seen", np.zeros(3), np.zeros(3), 0.0, 0, shown)

    box = AppearanceModels().with_sightings([seen(views["YcbCrackerBox"][0])])
    back = describe(ycb_view("YcbCrackerBox", 3.0))
    before = float(box.distances(back[None], number)[0, 0])
    box = box.with_sightings([seen(back)])
    assert float(box.distances(back[None], number)[0, 0]) == 0.0 < before
    mustard, cracker = box.distances(
        np.stack([views["YcbMustardBottle"][1], views["YcbCrackerBox"][1]]), number)[:, 0]
    assert mustard > cracker
