"""Mesh insertion into depth frames: z-buffer compositing, upright placement on a support,
and the shipped semi-synthetic kitchen frame reproduced from the YCB mustard mesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.geometry.insertion import (
    MeshCaster,
    Pinhole,
    back_project,
    composite,
    insert_into_frames,
    insert_mesh,
    load_mesh,
    place_on_support,
    support_height,
    upright_pose,
)
from app.geometry.open3d_import import open3d
from app.geometry.reconstruction import DepthFrame
from tests.conftest import shared_data
from tests.kitchen import world2map

CAMERA = Pinhole(width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0)
KITCHEN = Pinhole(width=640, height=480, fx=585.0, fy=585.0, cx=320.0, cy=240.0)
# the placement of the shipped frame's mustard bottle (map frame of tests.kitchen), found
# by a grid search over xy (1 cm) and yaw (15°) maximising the changed-pixel IoU
MUSTARD_XY = (-0.8875, 1.4972)
MUSTARD_YAW = np.pi


def _box(size: float, centre: tuple[float, float, float]) -> MeshCaster:
    mesh = open3d().geometry.TriangleMesh.create_box(size, size, size)
    mesh.translate(np.asarray(centre) - size / 2)
    return MeshCaster([mesh], [np.eye(4)])


def test_a_box_in_front_of_a_wall_replaces_the_wall_only_where_it_is_nearer() -> None:
    caster = _box(0.2, (0.0, 0.0, 1.1))           # front face at z = 1.0 m
    wall = np.full((48, 64), 2000, np.uint16)
    wall[0, :] = 0                                 # no reading: the mesh wins where it hits
    out = insert_mesh(wall, CAMERA, np.eye(4), caster)
    assert out.depth.dtype == np.uint16
    assert out.changed[24, 32] and out.depth[24, 32] == 1000
    assert not out.changed[24, 0] and out.depth[24, 0] == 2000
    # the face spans ±0.1 m at 1 m: ±6 pixels around the principal point
    assert out.changed.sum() == pytest.approx(13 * 13, abs=30)
    assert np.array_equal(out.depth[~out.changed], wall[~out.changed])
    behind = insert_mesh(np.full((48, 64), 500, np.uint16), CAMERA, np.eye(4), caster)
    assert not behind.changed.any()


def test_float_depth_stays_float_metres_and_invalid_readings_take_the_mesh() -> None:
    mesh_depth = np.zeros((4, 4), np.float32)
    mesh_depth[1:3, 1:3] = 1.5
    real = np.full((4, 4), 2.0, np.float32)
    real[1, 1], real[2, 2] = 0.0, np.nan
    real[1, 2] = 1.0                                   # the real surface is nearer here
    out = composite(real, mesh_depth)
    assert out.depth.dtype == np.float32
    assert out.changed.sum() == 3 and not out.changed[1, 2]
    assert out.depth[1, 1] == out.depth[2, 2] == out.depth[2, 1] == np.float32(1.5)
    with pytest.raises(ValueError, match="shape"):
        composite(real, np.zeros((2, 2), np.float32))


def test_frames_are_streamed_with_their_masks() -> None:
    caster = _box(0.2, (0.0, 0.0, 1.1))
    frames = (DepthFrame(np.full((48, 64), 3.0, np.float32), 60.0, 60.0, 32.0, 24.0, np.eye(4))
              for _ in range(3))
    out = list(insert_into_frames(frames, caster))
    assert len(out) == 3
    frame, mask = out[0]
    assert frame.depth[24, 32] == pytest.approx(1.0, abs=1e-5) and mask.sum() > 100


def test_support_height_is_the_level_surface_not_the_wall_or_the_object_on_it() -> None:
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (2000, 2)),
                             0.75 + rng.normal(0, 0.002, 2000)])
    wall = np.column_stack([np.full(500, 0.05), rng.uniform(-0.3, 0.3, 500),
                            rng.uniform(0, 2, 500)])
    can = np.column_stack([rng.uniform(-0.03, 0.03, (300, 2)), rng.uniform(0.75, 0.9, 300)])
    height = support_height(np.vstack([table, wall, can]), (0.0, 0.0))
    assert height == pytest.approx(0.75, abs=0.005)
    with pytest.raises(ValueError, match="points within"):
        support_height(table, (5.0, 5.0))


def test_upright_pose_puts_the_lowest_vertex_on_the_plane_and_the_footprint_at_xy() -> None:
    mesh = open3d().geometry.TriangleMesh.create_box(0.1, 0.2, 0.3)
    pose = upright_pose(mesh, (1.0, 2.0), 0.7, yaw=np.pi / 2)
    vertices = np.asarray(mesh.vertices) @ pose[:3, :3].T + pose[:3, 3]
    assert vertices[:, 2].min() == pytest.approx(0.7)
    assert vertices[:, :2].min(0) + vertices[:, :2].max(0) == pytest.approx([2.0, 4.0])
    assert np.ptp(vertices[:, 0]) == pytest.approx(0.2)     # turned by 90°


def test_place_on_support_stands_a_mesh_on_the_floor_it_sees() -> None:
    camera2map = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.5], [0, 0, 0, 1]])
    floor = np.full((48, 64), 1.5, np.float32)        # looking straight down at z = 0
    mesh = open3d().geometry.TriangleMesh.create_box(0.1, 0.1, 0.2)
    pose = place_on_support(mesh, floor, CAMERA, camera2map, (0.1, -0.1), radius=0.3)
    assert pose[:3, 3] == pytest.approx([0.05, -0.15, 0.0], abs=1e-3)
    points = back_project(floor, CAMERA, camera2map)
    assert points[:, 2] == pytest.approx(0.0, abs=1e-6) and len(points) == 48 * 64


def _kitchen_frame(root: Path) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(open3d().io.read_image(str(root / "frame-000000.depth.png")))
    pose = world2map(np.loadtxt(root / "gravity-direction.txt")) @ np.loadtxt(
        root / "frame-000000.pose.txt")
    return depth, pose


def test_the_shipped_semisynthetic_mustard_frame_is_reproduced() -> None:
    root = shared_data("real", "rgbd_7scenes_redkitchen")
    real = shared_data("real")
    depth, pose = _kitchen_frame(root)
    shipped = np.asarray(open3d().io.read_image(
        str(real / "semisynthetic" / "semisynth_frame-000000.depth_with_mustard.png")))
    # the shipped file also rounds every other pixel 1 mm down; the bottle changes 2,320
    truth = np.abs(shipped.astype(np.int64) - depth.astype(np.int64)) > 1
    assert truth.sum() == 2320
    mesh = load_mesh(real / "ycb_meshes" / "YcbMustardBottle" / "textured_simple_reoriented.obj")

    def iou(object2map: np.ndarray) -> float:
        changed = insert_mesh(depth, KITCHEN, pose, MeshCaster([mesh], [object2map])).changed
        return float((changed & truth).sum() / (changed | truth).sum())

    fitted = place_on_support(mesh, depth, KITCHEN, pose, MUSTARD_XY, MUSTARD_YAW, radius=0.15)
    assert fitted[2, 3] + np.asarray(mesh.vertices)[:, 2].min() == pytest.approx(-0.763, abs=0.01)
    assert iou(fitted) > 0.9                                              # measured 0.948
    # from the shipped pixels alone: their median map xy, yaw unknown (0)
    seen = back_project(np.where(truth, shipped, 0), KITCHEN, pose)
    guess = place_on_support(mesh, depth, KITCHEN, pose, np.median(seen[:, :2], 0), radius=0.15)
    assert iou(guess) > 0.8                                               # measured 0.839
