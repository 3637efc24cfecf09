"""Session reconstruction: surface points on the true surfaces, observed versus free
versus unobserved space, serialisation, streaming, and the real kitchen's two halves."""

from __future__ import annotations

import functools
import gc
import weakref
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial import cKDTree

from app.domain.observations import Camera
from app.geometry.reconstruction import (
    DepthFrame,
    Reconstruction,
    ReconstructionParams,
    cell_centers,
    cell_keys,
    reconstruct,
)
from tests.conftest import shared_data
from tests.rendering import Scene, box_mesh, floor_mesh, look_at, o3d, table_mesh

CAMERA = Camera(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)
PARAMS = ReconstructionParams(voxel_size=0.02)
BOX_SIZE = np.array([0.3, 0.2, 0.25])
BOX_CENTER = np.array([1.6, 0.0, 0.75 + 0.125])
TABLE_TOP = 0.75
WALL_X = 3.0


def kitchen_scene() -> Scene:
    """A floor, a wall at x = 3 m facing the camera, a table at x = 1.6 m, a box on it."""
    scene = Scene()
    scene.add_support(floor_mesh())
    wall = box_mesh(np.array([0.1, 6.0, 2.5]))
    wall.translate((WALL_X, -3.0, 0.0))
    scene.add_support(wall)
    scene.add_support(table_mesh((1.6, 0.0), (1.0, 0.8, TABLE_TOP)))
    scene.add_object(box_mesh(BOX_SIZE), (1.6, 0.0), TABLE_TOP, 0.0)
    return scene


def poses(n: int = 12) -> list[np.ndarray]:
    """A camera at 1.2 m sliding sideways at x = 0, looking at the table."""
    return [look_at(np.array([0.0, y, 1.2]), np.array([1.6, 0.3 * y, 0.7]))
            for y in np.linspace(-0.6, 0.6, n)]


def frames(scene: Scene, camera2maps: list[np.ndarray]) -> Iterator[DepthFrame]:
    for camera2map in camera2maps:
        depth, _ = scene.render(CAMERA, camera2map)
        yield DepthFrame(depth, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, camera2map)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return kitchen_scene()


@pytest.fixture(scope="module")
def rec(scene: Scene) -> Reconstruction:
    return reconstruct(frames(scene, poses()), PARAMS)


def test_points_lie_on_the_true_surfaces(scene: Scene, rec: Reconstruction) -> None:
    assert len(rec) > 5_000 and rec.frames == 12
    distance = scene.scene.compute_distance(o3d.core.Tensor(rec.points)).numpy()
    assert np.percentile(distance, 95) < PARAMS.voxel_size
    assert rec.normals.shape == rec.points.shape
    norm = np.linalg.norm(rec.normals, axis=1)
    assert np.all((np.abs(norm - 1) < 1e-3) | (norm == 0))
    # the floor's normals point up, the wall's towards the camera (−x)
    floor = rec.points[:, 2] < 0.02
    assert np.median(rec.normals[floor, 2]) > 0.9
    wall = rec.points[:, 0] > WALL_X - 0.02
    assert np.median(rec.normals[wall, 0]) < -0.9


def test_the_box_on_the_table_is_reconstructed(rec: Reconstruction) -> None:
    inside = np.all(np.abs(rec.points - BOX_CENTER) <= BOX_SIZE / 2 + PARAMS.voxel_size, axis=1)
    assert inside.sum() > 200
    top = rec.points[inside, 2].max()
    assert abs(top - (BOX_CENTER[2] + BOX_SIZE[2] / 2)) < PARAMS.voxel_size


def test_free_occupied_and_unobserved_space(rec: Reconstruction) -> None:
    free = np.array([[0.8, 0.0, 1.1], [2.5, 0.0, 1.4]])      # between camera and wall
    behind_wall = np.array([[3.4, 0.0, 1.0], [3.6, 0.5, 0.5]])
    out_of_view = np.array([[-1.0, 0.0, 1.2], [1.0, 0.0, 2.8], [0.5, 2.5, 1.0]])
    under_table_top = np.array([[1.6, 0.0, 0.5]])             # shadowed by the top and box
    assert rec.is_observed(free).all() and not rec.is_occupied(free).any()
    assert not rec.is_observed(behind_wall).any()
    assert not rec.is_observed(out_of_view).any()
    assert not rec.is_observed(under_table_top).any()
    # rays every 8th pixel end ~9 cm apart on the wall (320 × 240 here): occupied cells
    # there are sparse, and all touch the wall's face (x = 3 m is a cell boundary)
    occupied = cell_centers(rec.occupied, rec.observed_cell)
    facing = (np.abs(occupied[:, 1]) < 0.5) & (occupied[:, 2] > 1.0) & (occupied[:, 2] < 1.5)
    assert facing.sum() > 20
    assert np.all(np.abs(occupied[facing, 0] - WALL_X) <= rec.observed_cell / 2 + 1e-6)
    assert np.all(np.isin(rec.occupied, rec.observed))
    assert np.all(np.diff(rec.observed) > 0) and np.all(np.diff(rec.occupied) > 0)


def test_pixels_without_reading_mark_nothing() -> None:
    blank = DepthFrame(np.zeros((240, 320), np.float32), CAMERA.fx, CAMERA.fy, CAMERA.cx,
                       CAMERA.cy, look_at(np.zeros(3), np.array([1.0, 0.0, 0.0])))
    rec = reconstruct([blank], PARAMS)
    assert rec.frames == 1 and len(rec) == 0
    assert rec.observed.size == 0 and rec.occupied.size == 0
    assert not rec.is_observed(np.array([[0.5, 0.0, 0.0]])).any()


def test_readings_beyond_depth_max_are_ignored(scene: Scene) -> None:
    near = ReconstructionParams(voxel_size=0.02, depth_max=2.5)
    rec = reconstruct(frames(scene, poses(4)), near)
    assert len(rec) > 0 and rec.points[:, 0].max() < 2.6
    assert not rec.is_observed(np.array([[2.7, 0.0, 1.4]])).any()


def test_round_trip_through_bytes(rec: Reconstruction) -> None:
    back = Reconstruction.from_bytes(rec.to_bytes())
    for name in ("points", "normals", "observed", "occupied"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
        assert getattr(back, name).dtype == getattr(rec, name).dtype
    assert back.frames == rec.frames and back.observed_cell == rec.observed_cell
    with pytest.raises(ValueError):
        Reconstruction.from_bytes(b"not an npz")


def test_frames_stream_one_at_a_time_with_progress(scene: Scene) -> None:
    """A generator is consumed lazily and a frame is dropped once integrated: memory
    stays bounded by one frame whatever the session's length."""
    alive: list[weakref.ref[np.ndarray]] = []
    shares: list[float] = []

    def generate() -> Iterator[DepthFrame]:
        for frame in frames(scene, poses(6)):
            gc.collect()
            assert sum(ref() is not None for ref in alive) <= 1
            alive.append(weakref.ref(frame.depth))
            yield frame

    rec = reconstruct(generate(), ReconstructionParams(voxel_size=0.02, frame_stride=2),
                      progress=shares.append, total=6)
    assert rec.frames == 3 and len(rec) > 0
    assert shares == sorted(shares) and shares[-1] == 1.0 and len(shares) == 7


def test_cell_keys_pack_and_unpack() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-1000.0, 1000.0, (1000, 3))
    keys = cell_keys(xyz, 0.05)
    centres = cell_centers(keys, 0.05)
    assert np.all(np.abs(centres - xyz) <= 0.025 + 1e-9)
    order = np.lexsort(np.floor(xyz / 0.05).T[::-1])
    assert np.all(np.diff(keys[order]) >= 0)
    with pytest.raises(ValueError):
        cell_keys(np.array([[1e6, 0.0, 0.0]]), 0.05)
    rec = Reconstruction(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), 0.05,
                         np.sort(keys), np.sort(keys), 0)
    assert rec.is_observed(xyz).all()
    assert not rec.is_observed(np.array([[1e6, 0.0, 0.0], [0.0, 0.0, 1e5]])).any()


@functools.cache
def kitchen_half(parity: int, params: ReconstructionParams = ReconstructionParams()
                 ) -> Reconstruction:
    """The real RedKitchen's even (0) or odd (1) frames reconstructed, once per run."""
    from tests.kitchen import CAMERA as KINECT
    from tests.kitchen import load_kitchen

    kitchen = load_kitchen(shared_data("real", "rgbd_7scenes_redkitchen"))

    def generate() -> Iterator[DepthFrame]:
        for depth, pose in zip(kitchen.depth[parity::2], kitchen.camera2map[parity::2],
                               strict=True):
            yield DepthFrame(depth.astype(np.float32) / KINECT.depth_scale, KINECT.fx,
                             KINECT.fy, KINECT.cx, KINECT.cy, pose)

    return reconstruct(generate(), params)


def test_kitchen_halves_reconstruct_alike() -> None:
    """The kitchen does not change between its even and odd frames: the two clouds agree
    to a few centimetres and observed mostly the same space."""
    even, odd = kitchen_half(0), kitchen_half(1)
    assert even.frames == odd.frames == 50 and min(len(even), len(odd)) > 10_000
    distance, _ = cKDTree(odd.points).query(even.points)
    assert np.median(distance) < 0.01 and np.percentile(distance, 90) < 0.03
    both = np.intersect1d(even.observed, odd.observed).size
    assert both > 0.7 * min(even.observed.size, odd.observed.size)


def test_an_empty_session_is_an_empty_reconstruction() -> None:
    rec = reconstruct(iter(()), PARAMS)
    assert rec.frames == 0 and len(rec) == 0 and rec.observed.size == 0
    assert Reconstruction.from_bytes(rec.to_bytes()).frames == 0


def test_surfaces_seen_too_few_times_give_no_points(scene: Scene) -> None:
    """One frame gives each voxel a weight of 1, under the threshold of 2: no points (and
    no error from open3d), but the observed space is there."""
    rec = reconstruct(frames(scene, poses(1)), PARAMS)
    assert rec.frames == 1 and len(rec) == 0 and rec.observed.size > 0


@pytest.mark.parametrize(("error", "names"), [
    (ImportError("No module named 'open3d'"), ("open3d-cpu", "libusb-1.0-0")),
    (OSError("libusb-1.0.so.0: cannot open shared object file"), ("libusb-1.0-0",)),
])
def test_a_missing_open3d_says_what_to_install(
    monkeypatch: pytest.MonkeyPatch, error: Exception, names: tuple[str, ...],
) -> None:
    from app.geometry import open3d_import
    from app.geometry.open3d_import import GeometryUnavailable, open3d

    def failing() -> object:
        raise error

    monkeypatch.setattr(open3d_import, "_load", failing)
    with pytest.raises(GeometryUnavailable) as raised:
        open3d.__wrapped__()
    assert all(name in str(raised.value) for name in names)
    assert isinstance(raised.value, RuntimeError)
