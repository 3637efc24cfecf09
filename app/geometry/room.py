"""A synthetic room of known geometry and a robot patrol through it, rendered with
open3d's ``RaycastingScene``: the ground truth for the geometry benchmark and evaluation.

The room is ``size`` × ``size`` metres centred on the map origin (floor z = 0, walls
``height`` high), with tables and boxes on the floor and on the tables. ``render_depth``
casts one ray through the centre of every pixel (pixel centres at integer coordinates,
``cx = 319.5`` for 640 columns) and returns the depth along the optical axis, 0 where a
ray hits nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from app.domain.observations import Camera
from app.geometry.open3d_import import open3d

if TYPE_CHECKING:
    import open3d as o3d

FloatArray = NDArray[np.float64]

CAMERA = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                depth_scale=1000.0, min_range=0.3, max_range=4.0)


@dataclass(frozen=True)
class Box:
    """A true axis-aligned box in the map frame: centre and extents (3,) metres."""

    center: FloatArray
    size: FloatArray

    def contains(self, xyz: FloatArray, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which of the points (N, 3) lie inside the box grown by ``margin``."""
        half = 0.5 * self.size + margin
        inside: NDArray[np.bool_] = np.all(np.abs(np.asarray(xyz) - self.center) <= half,
                                           axis=1)
        return inside


@dataclass
class Room:
    """Triangle meshes (legacy open3d, map frame) and the true boxes of the objects
    (``boxes``; walls, floor and tables are support, not objects)."""

    size: float = 5.0
    height: float = 2.5
    meshes: list[o3d.geometry.TriangleMesh] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)

    def add_box(self, center: tuple[float, float, float], size: tuple[float, float, float],
                *, is_object: bool = True) -> None:
        """An axis-aligned box mesh of extents ``size`` centred at ``center``."""
        c, s = np.asarray(center, float), np.asarray(size, float)
        mesh = open3d().geometry.TriangleMesh.create_box(*map(float, s))
        mesh.translate(c - 0.5 * s)
        self.meshes.append(mesh)
        if is_object:
            self.boxes.append(Box(c, s))

    def add_table(self, xy: tuple[float, float], size: tuple[float, float, float]) -> float:
        """A table (4 cm top whose upper face is at ``size[2]``, four legs); returns the
        height of its top."""
        w, d, h = size
        self.add_box((xy[0], xy[1], h - 0.02), (w, d, 0.04), is_object=False)
        for sx in (-1, 1):
            for sy in (-1, 1):
                self.add_box((xy[0] + sx * (w / 2 - 0.05), xy[1] + sy * (d / 2 - 0.05),
                              (h - 0.04) / 2), (0.05, 0.05, h - 0.04), is_object=False)
        return h

    def scene(self) -> Any:
        """A ``RaycastingScene`` holding every mesh (build once, render many frames)."""
        o3d = open3d()
        scene = o3d.t.geometry.RaycastingScene()
        for mesh in self.meshes:
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        return scene

    def distance(self, scene: Any, xyz: NDArray[np.floating[Any]]) -> FloatArray:
        """Unsigned distance (N,) of the points to the nearest true surface."""
        query = open3d().core.Tensor(np.asarray(xyz, np.float32).reshape(-1, 3))
        return np.asarray(scene.compute_distance(query).numpy(), np.float64)


def default_room(size: float = 5.0, height: float = 2.5) -> Room:
    """The benchmark room: 10 cm walls, a floor, two tables with boxes on them and
    boxes on the floor (a fixed layout, so runs compare)."""
    room = Room(size=size, height=height)
    half, wall = size / 2, 0.1
    room.add_box((0.0, 0.0, -0.05), (size + 2 * wall, size + 2 * wall, 0.1), is_object=False)
    for sign in (-1, 1):
        room.add_box((sign * (half + wall / 2), 0.0, height / 2), (wall, size, height),
                     is_object=False)
        room.add_box((0.0, sign * (half + wall / 2), height / 2), (size, wall, height),
                     is_object=False)
    top = room.add_table((1.3, 1.3), (1.2, 0.8, 0.75))
    room.add_box((1.1, 1.2, top + 0.15), (0.3, 0.2, 0.3))
    room.add_box((1.6, 1.45, top + 0.06), (0.15, 0.15, 0.12))
    top = room.add_table((-1.4, 0.2), (0.8, 1.4, 0.72))
    room.add_box((-1.4, 0.5, top + 0.1), (0.25, 0.25, 0.2))
    room.add_box((0.9, -1.6, 0.25), (0.6, 0.4, 0.5))
    room.add_box((-1.2, -1.7, 0.4), (0.5, 0.5, 0.8))
    room.add_box((0.2, 1.9, 0.2), (0.4, 0.3, 0.4))
    return room


def look_at(eye: FloatArray, target: FloatArray) -> FloatArray:
    """camera2map (4, 4) of an optical camera (x right, y down, z forward) at ``eye``
    looking at ``target``, level (no roll)."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    out = np.eye(4)
    out[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    out[:3, 3] = eye
    return out


def patrol_poses(n: int, room: Room, *, phase: float = 0.0, camera_height: float = 1.1,
                 ) -> FloatArray:
    """camera2map (n, 4, 4) of a robot driving one loop around the room centre (radius
    30 % of the room) and looking ahead and inward, slightly down, panning ±35° so that
    walls, floor and furniture are all seen. ``phase`` (radians) starts the loop
    elsewhere: a second patrol of the same room."""
    angle = phase + 2 * np.pi * np.arange(n) / max(n, 1)
    radius = 0.3 * room.size
    eye = np.stack([radius * np.cos(angle), radius * np.sin(angle),
                    np.full(n, camera_height)], axis=1)
    heading = angle + np.pi / 2 + np.deg2rad(40.0) + np.deg2rad(35.0) * np.sin(5 * angle)
    reach = 1.5
    target = eye + np.stack([reach * np.cos(heading), reach * np.sin(heading),
                             np.full(n, -0.45)], axis=1)
    return np.stack([look_at(e, t) for e, t in zip(eye, target, strict=True)])


def render_depth(scene: Any, camera: Camera, camera2map: FloatArray) -> NDArray[np.float32]:
    """Depth (H, W) float32 metres along the optical axis from ``camera2map`` (0 = no
    hit), one ray through each pixel centre."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    in_camera = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                          np.ones(u.shape)], axis=-1)
    direction = in_camera @ camera2map[:3, :3].T
    origin = np.broadcast_to(camera2map[:3, 3], direction.shape)
    rays = np.concatenate([origin, direction], axis=-1).astype(np.float32)
    t = scene.cast_rays(open3d().core.Tensor(rays))["t_hit"].numpy()
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)
