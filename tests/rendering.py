"""Depth frames of known geometry rendered with open3d's ``RaycastingScene``, for tests.

A scene is a floor (z = 0), optionally a table, and objects (boxes or real YCB meshes)
standing on a support with a yaw about z. ``render`` casts one ray through the centre of
every pixel (u, v) (the convention of ``cx = 319.5``: pixel centres at integer
coordinates) and returns the depth along the optical axis and the object each ray hit.
``app.simulator.depth.kinect_noise`` turns a render into a 16-bit Kinect-like frame.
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
try:
    import open3d as o3d
except ImportError as error:  # not installed, or installed without libusb-1.0-0
    pytest.skip(f"open3d (pip: open3d-cpu; apt: libusb-1.0-0) is needed to render depth: "
                f"{error}", allow_module_level=True)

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
    local: list[tuple[o3d.geometry.TriangleMesh, FloatArray, FloatArray]] = field(
        default_factory=list
    )
    truth_offset: list[FloatArray] = field(default_factory=list)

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
        self.local.append((mesh, rotation, np.array([middle[0], middle[1], low[2]])))
        self.truth_offset.append(np.array([xy[0], xy[1], base_z]))
        index = len(self.truth)
        self.object_of_geometry[int(geometry)] = index
        size = high - low
        self.truth.append(Truth(np.array([xy[0], xy[1], base_z + 0.5 * size[2]]), size, yaw))
        return index

    def render(
        self, camera: Camera, camera2map: FloatArray, *, objects_only: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Depth (H, W) float32 metres along the optical axis (0 = no hit) and the object
        index hit by each pixel (H, W), -1 for support or nothing.

        ``objects_only`` casts only the rays inside the rectangle that holds every
        object's projected box (plus a margin), leaving the rest of the frame without
        readings: the same depth wherever a tight 2D box of an object can lie, for a
        fraction of the time.
        """
        u0, v0, u1, v1 = 0, 0, camera.width, camera.height
        if objects_only:
            boxes = [self._projected(i, camera, camera2map) for i in range(len(self.truth))]
            seen = [b for b in boxes if b is not None]
            if seen:
                u0, v0 = min(b[0] for b in seen), min(b[1] for b in seen)
                u1, v1 = max(b[2] for b in seen), max(b[3] for b in seen)
        depth = np.zeros((camera.height, camera.width), np.float32)
        instance = np.full((camera.height, camera.width), -1, np.int32)
        if u1 <= u0 or v1 <= v0:
            return depth, instance
        v, u = np.mgrid[v0:v1, u0:u1]
        hit = self.scene.cast_rays(o3d.core.Tensor(_rays(camera, camera2map, u, v)))
        t = hit["t_hit"].numpy()
        depth[v0:v1, u0:u1] = np.where(np.isfinite(t), t, 0.0)
        ids = hit["geometry_ids"].numpy().astype(np.int64)
        lookup = np.full(max(self.object_of_geometry, default=0) + 2, -1, np.int32)
        for geometry, index in self.object_of_geometry.items():
            lookup[geometry] = index
        ids = np.where(ids < len(lookup) - 1, ids, len(lookup) - 1)
        instance[v0:v1, u0:u1] = lookup[ids]
        return depth, instance

    def _projected(self, index: int, camera: Camera, camera2map: FloatArray
                   ) -> tuple[int, int, int, int] | None:
        """Pixel rectangle [u0, v0, u1) x [v0, v1) around object ``index``'s projected
        box, 2 pixels of margin, clipped to the image; None when behind the camera."""
        t = self.truth[index]
        c, s = np.cos(t.yaw), np.sin(t.yaw)
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        corners = t.center + (0.5 * signs * t.size) @ np.array(
            [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
        )
        in_camera = (corners - camera2map[:3, 3]) @ camera2map[:3, :3]
        if np.any(in_camera[:, 2] <= 0):
            return None
        u = camera.fx * in_camera[:, 0] / in_camera[:, 2] + camera.cx
        v = camera.fy * in_camera[:, 1] / in_camera[:, 2] + camera.cy
        u0, u1 = max(int(u.min()) - 2, 0), min(int(u.max()) + 3, camera.width)
        v0, v1 = max(int(v.min()) - 2, 0), min(int(v.max()) + 3, camera.height)
        return (u0, v0, u1, v1) if u1 > u0 and v1 > v0 else None


    def visible_fractions(self, camera: Camera, camera2map: FloatArray,
                          instance: NDArray[np.int32]) -> FloatArray:
        """The share of each object's silhouette (N,) that ``instance`` (a render from
        ``camera2map``) shows: its pixels over those of the object rendered alone (the
        rays of its rectangle cast into its own mesh, in the mesh's frame)."""
        out = np.zeros(len(self.truth))
        for index, (mesh, rotation, shift) in enumerate(self.local):
            window = self._projected(index, camera, camera2map)
            if window is None:
                continue
            u0, v0, u1, v1 = window
            v, u = np.mgrid[v0:v1, u0:u1]
            rays = _rays(camera, camera2map, u, v).reshape(-1, 6).astype(np.float64)
            # world = R (p - shift) + T  <=>  p = R^T (world - T) + shift
            rays[:, :3] = (rays[:, :3] - self.truth_offset[index]) @ rotation + shift
            rays[:, 3:] = rays[:, 3:] @ rotation
            hit = _alone(mesh).cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
            silhouette = int(np.isfinite(hit["t_hit"].numpy()).sum())
            if silhouette:
                out[index] = min(1.0, float((instance == index).sum()) / silhouette)
        return out


_ALONE: dict[int, tuple[o3d.geometry.TriangleMesh, o3d.t.geometry.RaycastingScene]] = {}


def _alone(mesh: o3d.geometry.TriangleMesh) -> o3d.t.geometry.RaycastingScene:
    """A scene holding only ``mesh`` in its own frame, built once per mesh."""
    cached = _ALONE.get(id(mesh))
    if cached is None or cached[0] is not mesh:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        cached = _ALONE[id(mesh)] = (mesh, scene)
    return cached[1]


def _rays(camera: Camera, camera2map: FloatArray, u: NDArray[np.int_], v: NDArray[np.int_]
          ) -> NDArray[np.float32]:
    """open3d rays (..., 6) through the centres of pixels (u, v), direction scaled so that
    its optical-axis component is 1 (the hit distance is then the depth)."""
    in_camera = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], axis=-1
    )
    direction = in_camera @ camera2map[:3, :3].T
    origin = np.broadcast_to(camera2map[:3, 3], direction.shape)
    return np.concatenate([origin, direction], axis=-1).astype(np.float32)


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


def random_scene(rng: np.random.Generator, meshes: dict[str, o3d.geometry.TriangleMesh],
                 ) -> tuple[Scene, FloatArray]:
    """A floor, a table 60 % of the time, 3 to 6 objects on it (or on the floor) — YCB
    meshes (60 %) and boxes of 5 to 40 cm — at random places and yaws, 25 cm apart, and
    a camera 1 to 2.5 m away at 1 to 1.6 m height looking at the table: the scene and
    its camera2map (4, 4)."""
    scene = Scene()
    scene.add_support(floor_mesh())
    if rng.random() < 0.6:
        width, depth, height = rng.uniform(0.9, 1.6), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.8)
        scene.add_support(table_mesh((0.0, 0.0), (width, depth, height)))
        base, reach = height, np.array([width / 2 - 0.12, depth / 2 - 0.12])
    else:
        base, reach = 0.0, np.array([1.0, 1.0])
    names = sorted(meshes)
    placed: list[FloatArray] = []
    for _ in range(int(rng.integers(3, 7))):
        for _ in range(30):
            xy = rng.uniform(-reach, reach)
            if all(np.hypot(*(xy - p)) > 0.25 for p in placed):
                break
        else:
            continue
        placed.append(xy)
        yaw = float(rng.uniform(-np.pi, np.pi))
        if names and rng.random() < 0.6:
            mesh = meshes[names[int(rng.integers(len(names)))]]
        else:
            mesh = box_mesh(rng.uniform([0.05, 0.05, 0.05], [0.35, 0.35, 0.4]))
        scene.add_object(mesh, (float(xy[0]), float(xy[1])), base, yaw)
    distance, bearing = rng.uniform(1.0, 2.5), rng.uniform(-np.pi, np.pi)
    eye = np.array([distance * np.cos(bearing), distance * np.sin(bearing),
                    rng.uniform(1.0, 1.6)])
    target = np.array([*rng.uniform(-0.2, 0.2, 2), base])
    return scene, look_at(eye, target)
