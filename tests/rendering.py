"""Depth frames of known geometry rendered with open3d's ``RaycastingScene``, for tests.

A scene is a floor (z = 0), optionally a table, and objects (boxes or real YCB meshes)
standing on a support with a yaw about z. ``render`` casts one ray through the centre of
every pixel (u, v) (the convention of ``cx = 319.5``: pixel centres at integer
coordinates) and returns the depth along the optical axis and the object each ray hit.
The ground truth of an object is its gravity-aligned box: the axis-aligned box of the
mesh in its own frame, turned by its yaw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from app.domain.observations import Camera

# open3d-cpu is in the test extra; its wheel needs the Debian library libusb-1.0-0
o3d = pytest.importorskip(
    "open3d", reason="open3d (pip: open3d-cpu; apt: libusb-1.0-0) is needed to render depth",
    exc_type=ImportError,
)

FloatArray = NDArray[np.float64]

YCB = (
    "YcbCrackerBox", "YcbMasterChefCan", "YcbMustardBottle", "YcbPowerDrill",
    "YcbTomatoSoupCan", "YcbBanana", "YcbScissors",
)


@dataclass(frozen=True)
class Truth:
    """An object's true gravity-aligned box in the map frame."""

    center: FloatArray
    size: FloatArray
    yaw: float


@dataclass
class Scene:
    """Triangle meshes in the map frame; ``truth[i]`` is object i's box (i >= 0);
    support geometry (floor, table) has no truth and its ids are not objects."""

    scene: o3d.t.geometry.RaycastingScene = field(
        default_factory=o3d.t.geometry.RaycastingScene
    )
    truth: list[Truth] = field(default_factory=list)
    object_of_geometry: dict[int, int] = field(default_factory=dict)

    def add_support(self, mesh: o3d.geometry.TriangleMesh) -> None:
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))

    def add_object(
        self, mesh: o3d.geometry.TriangleMesh, xy: tuple[float, float], base_z: float,
        yaw: float,
    ) -> int:
        """Put ``mesh`` (its own frame, z up) with its bottom at ``base_z``, its box centre
        at ``xy`` and turned by ``yaw``; returns the object index."""
        vertices = np.asarray(mesh.vertices)
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        middle = 0.5 * (low + high)
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        placed = o3d.geometry.TriangleMesh(mesh)
        placed.translate(-np.array([middle[0], middle[1], low[2]]))
        placed.rotate(rotation, center=(0.0, 0.0, 0.0))
        placed.translate((xy[0], xy[1], base_z))
        geometry = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(placed))
        index = len(self.truth)
        self.object_of_geometry[int(geometry)] = index
        size = high - low
        self.truth.append(Truth(np.array([xy[0], xy[1], base_z + 0.5 * size[2]]), size, yaw))
        return index

    def render(
        self, camera: Camera, camera2map: FloatArray
    ) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Depth (H, W) float32 metres along the optical axis (0 = no hit) and the object
        index hit by each pixel (H, W), -1 for support or nothing."""
        v, u = np.mgrid[0:camera.height, 0:camera.width]
        in_camera = np.stack(
            [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)],
            axis=-1,
        )
        direction = in_camera @ camera2map[:3, :3].T  # camera z component 1: t = depth
        origin = np.broadcast_to(camera2map[:3, 3], direction.shape)
        rays = np.concatenate([origin, direction], axis=-1).astype(np.float32)
        hit = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
        ids = hit["geometry_ids"].numpy().astype(np.int64)
        lookup = np.full(max(self.object_of_geometry, default=0) + 2, -1, np.int32)
        for geometry, index in self.object_of_geometry.items():
            lookup[geometry] = index
        ids = np.where(ids < len(lookup) - 1, ids, len(lookup) - 1)
        return depth, lookup[ids]


def box_mesh(size: FloatArray) -> o3d.geometry.TriangleMesh:
    """A box of extents ``size`` (3,) metres with its minimum corner at the origin."""
    return o3d.geometry.TriangleMesh.create_box(float(size[0]), float(size[1]), float(size[2]))


def floor_mesh(half: float = 10.0) -> o3d.geometry.TriangleMesh:
    """A 1 cm thick slab whose top is the plane z = 0."""
    mesh = box_mesh(np.array([2 * half, 2 * half, 0.01]))
    mesh.translate((-half, -half, -0.01))
    return mesh


def table_mesh(center_xy: tuple[float, float], size: tuple[float, float, float]
               ) -> o3d.geometry.TriangleMesh:
    """A table: a 4 cm top whose upper face is at ``size[2]``, on four legs."""
    w, d, h = size
    top = box_mesh(np.array([w, d, 0.04]))
    top.translate((center_xy[0] - w / 2, center_xy[1] - d / 2, h - 0.04))
    mesh = top
    for sx in (-1, 1):
        for sy in (-1, 1):
            leg = box_mesh(np.array([0.05, 0.05, h - 0.04]))
            leg.translate((center_xy[0] + sx * (w / 2 - 0.05) - 0.025,
                           center_xy[1] + sy * (d / 2 - 0.05) - 0.025, 0.0))
            mesh += leg
    return mesh


def load_ycb(folder: Path) -> dict[str, o3d.geometry.TriangleMesh]:
    """The YCB meshes of ``folder`` by name (``textured_simple_reoriented.obj``, metres)."""
    out = {}
    for name in YCB:
        path = folder / name / "textured_simple_reoriented.obj"
        if path.exists():
            # geometry only: the materials are not needed and open3d warns about them
            loaded = o3d.io.read_triangle_mesh(str(path))
            out[name] = o3d.geometry.TriangleMesh(loaded.vertices, loaded.triangles)
    return out


def look_at(eye: FloatArray, target: FloatArray) -> FloatArray:
    """camera2map (4, 4) of an optical camera at ``eye`` looking at ``target``, level."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    out = np.eye(4)
    out[:3, :3] = np.stack([right, down, forward], axis=1)
    out[:3, 3] = eye
    return out


def kinect_noise(depth: NDArray[np.float32], rng: np.random.Generator,
                 dropout: float = 0.02, depth_scale: float = 1000.0) -> NDArray[np.uint16]:
    """A Kinect-like 16-bit depth image: axial noise σ = 1.2 mm + 1.9 mm·(z − 0.4)²
    (Nguyen et al. 2012), random missing readings, quantised to 1 / depth_scale."""
    z = depth.astype(np.float64)
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    noisy = z + rng.normal(size=z.shape) * sigma
    noisy[(z <= 0) | (rng.random(z.shape) < dropout)] = 0.0
    return np.clip(np.rint(noisy * depth_scale), 0, 65535).astype(np.uint16)


def modal_bboxes(instance: NDArray[np.int32], n_objects: int, min_pixels: int = 80
                 ) -> tuple[FloatArray, NDArray[np.int64]]:
    """Tight 2D boxes [u_min, v_min, u_max, v_max] of the objects seen in at least
    ``min_pixels`` pixels that do not touch the image border, and their indices."""
    height, width = instance.shape
    v, u = np.nonzero(instance >= 0)
    ids = instance[v, u]
    boxes, kept = [], []
    for i in np.flatnonzero(np.bincount(ids, minlength=n_objects) >= min_pixels):
        mine = ids == i
        box = [u[mine].min(), v[mine].min(), u[mine].max() + 1, v[mine].max() + 1]
        if box[0] == 0 or box[1] == 0 or box[2] == width or box[3] == height:
            continue
        boxes.append(box)
        kept.append(i)
    return np.array(boxes, float).reshape(-1, 4), np.array(kept, np.int64)
