"""Insert a triangle mesh into real or rendered depth frames: semi-synthetic "object
added" session pairs with exact ground truth.

*Robust and Efficient Object Change Detection by Combining Global Semantic Information and
Local Geometric Verification* (seed 004, section IV) evaluates novel-object detection on
reconstructions of rooms where known objects were placed between observations. Here the
objects are YCB meshes ray cast into the depth images of a session (open3d
``RaycastingScene``) and composited by z-buffer: a pixel takes the nearer of the real
reading and the mesh, and the mesh where the sensor read nothing. Nothing is removed from
the real depth, so an inserted object hides what stands behind it, as a real one would.

Frames: the camera's optical frame (x right, y down, z forward), ``camera2map`` =
T_map_camera, the map's z up; a pixel (u, v) is the ray through the pixel coordinates
(u, v) of the pinhole model (``u = fx·x/z + cx``), its depth the z of the hit.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.domain.observations import Camera
from app.geometry.open3d_import import open3d
from app.geometry.reconstruction import DepthFrame

FloatArray = NDArray[np.float64]


Pinhole = Camera
"""Intrinsics of a depth image (the domain's ``Camera``: size, focal lengths, principal
point; its depth scale and range are not used here)."""


@dataclass(frozen=True)
class Insertion:
    """The composited depth (same shape, dtype and scale as the input) and the mask (H, W)
    of the pixels whose value changed."""

    depth: NDArray[Any]
    changed: NDArray[np.bool_]


def load_mesh(path: Path) -> Any:
    """The geometry of the mesh file at ``path`` (metres) as a legacy open3d
    ``TriangleMesh``: vertices and triangles only, since ray casting needs no materials
    (and the tensor conversion warns about YCB's several). ``ValueError`` when the file
    holds no triangles."""
    o3d = open3d()
    read = o3d.io.read_triangle_mesh(str(path))
    if len(read.triangles) == 0:
        raise ValueError(f"no triangles in {path}")
    return o3d.geometry.TriangleMesh(read.vertices, read.triangles)


def posed(mesh: Any, object2map: FloatArray) -> Any:
    """A copy of the legacy ``mesh`` moved by the 4 × 4 pose ``object2map``."""
    out = open3d().geometry.TriangleMesh(mesh)
    out.transform(np.asarray(object2map, np.float64))
    return out


class MeshCaster:
    """A ``RaycastingScene`` of posed meshes, built once and cast from many cameras."""

    def __init__(self, meshes: Sequence[Any], poses: Sequence[FloatArray]) -> None:
        o3d = open3d()
        self._scene = o3d.t.geometry.RaycastingScene()
        for mesh, pose in zip(meshes, poses, strict=True):
            self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(posed(mesh, pose)))

    def depth(self, camera: Pinhole, camera2map: FloatArray) -> NDArray[np.float32]:
        """The meshes' depth (H, W) float32 metres along the optical axis, 0 = no hit."""
        v, u = np.mgrid[0:camera.height, 0:camera.width]
        ray = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                        np.ones(u.shape)], axis=-1)
        pose = np.asarray(camera2map, np.float64)
        direction = ray @ pose[:3, :3].T          # t along a ray with z = 1 is the depth
        origin = np.broadcast_to(pose[:3, 3], direction.shape)
        rays = np.concatenate([origin, direction], axis=-1).astype(np.float32)
        t = self._scene.cast_rays(open3d().core.Tensor(rays))["t_hit"].numpy()
        return np.where(np.isfinite(t) & (t > 0), t, 0.0).astype(np.float32)

    def distance(self, xyz: NDArray[np.floating[Any]]) -> FloatArray:
        """Unsigned distance (N,) of map-frame points to the nearest mesh surface."""
        query = open3d().core.Tensor(np.asarray(xyz, np.float32).reshape(-1, 3))
        return np.asarray(self._scene.compute_distance(query).numpy(), np.float64)


def composite(depth: NDArray[Any], mesh_depth: NDArray[np.float32], depth_scale: float = 1000.0
              ) -> Insertion:
    """Z-buffer ``mesh_depth`` (metres, 0 = no hit) into ``depth``: uint16 values of
    1 / ``depth_scale`` metres, or floating metres (``depth_scale`` ignored); 0 or a
    non-finite value is no reading. A pixel changes where the mesh is hit and is nearer
    than the reading, or there is no reading."""
    real = np.asarray(depth)
    if real.shape != mesh_depth.shape:
        raise ValueError(f"depth {real.shape} and mesh depth {mesh_depth.shape} differ in shape")
    if np.issubdtype(real.dtype, np.integer):
        info = np.iinfo(real.dtype)
        rendered = np.clip(np.rint(mesh_depth.astype(np.float64) * depth_scale), 0, info.max)
        rendered = rendered.astype(real.dtype)
        hit = rendered > 0
    else:
        rendered = mesh_depth.astype(real.dtype)
        hit = mesh_depth > 0
    empty = ~np.isfinite(real) | (real <= 0) if real.dtype.kind == "f" else real == 0
    changed = hit & (empty | (rendered < real))
    out = real.copy()
    out[changed] = rendered[changed]
    return Insertion(out, changed)


def insert_mesh(depth: NDArray[Any], camera: Pinhole, camera2map: FloatArray,
                caster: MeshCaster, depth_scale: float = 1000.0) -> Insertion:
    """The depth image seen from ``camera2map`` with the caster's meshes inserted."""
    return composite(depth, caster.depth(camera, camera2map), depth_scale)


def insert_into_frames(frames: Iterable[DepthFrame], caster: MeshCaster
                       ) -> Iterator[tuple[DepthFrame, NDArray[np.bool_]]]:
    """Each float-metre ``DepthFrame`` with the meshes inserted, and its changed mask
    (streamed: one frame at a time)."""
    for frame in frames:
        camera = Pinhole(frame.depth.shape[1], frame.depth.shape[0], frame.fx, frame.fy,
                         frame.cx, frame.cy)
        result = insert_mesh(frame.depth, camera, frame.camera2map, caster)
        yield replace(frame, depth=result.depth), result.changed


def back_project(depth: NDArray[Any], camera: Pinhole, camera2map: FloatArray,
                 depth_scale: float = 1000.0) -> FloatArray:
    """Map-frame points (N, 3) of the valid pixels of ``depth`` (uint16 scaled by
    ``depth_scale``, or float metres)."""
    real = np.asarray(depth)
    metres = (real.astype(np.float64) / depth_scale if np.issubdtype(real.dtype, np.integer)
              else real.astype(np.float64))
    v, u = np.nonzero(np.isfinite(metres) & (metres > 0))
    z = metres[v, u]
    local = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z],
                     axis=1)
    pose = np.asarray(camera2map, np.float64)
    return local @ pose[:3, :3].T + pose[:3, 3]


def support_height(points: NDArray[np.floating[Any]], xy: Sequence[float] | FloatArray,
                   radius: float = 0.08, bin_size: float = 0.01, min_points: int = 30
                   ) -> float:
    """The height (map z) of the horizontal surface under map position ``xy``: the
    densest ``bin_size`` slice of the points within ``radius`` of ``xy`` (a level surface
    puts its points in one slice; walls and object sides spread over many), refined to
    the median z of the points in and next to that slice. ``ValueError`` when fewer than
    ``min_points`` points lie there."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    near = pts[np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) <= radius]
    if len(near) < min_points:
        raise ValueError(f"only {len(near)} points within {radius} m of {tuple(xy)}")
    z = near[:, 2]
    slices = np.floor((z - z.min()) / bin_size).astype(np.int64)
    densest = int(np.argmax(np.bincount(slices)))
    return float(np.median(z[np.abs(slices - densest) <= 1]))


def upright_pose(mesh: Any, xy: Sequence[float] | FloatArray, height: float, yaw: float = 0.0
                 ) -> FloatArray:
    """object2map (4, 4) standing ``mesh`` (its +z up, as YCB's reoriented meshes) on the
    plane z = ``height``: turned by ``yaw`` about z, the centre of its footprint's
    bounding box at ``xy`` and its lowest vertex on the plane."""
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    vertices = np.asarray(mesh.vertices, np.float64) @ rotation.T
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = [xy[0] - 0.5 * (low[0] + high[0]), xy[1] - 0.5 * (low[1] + high[1]),
                   height - low[2]]
    return pose


def place_on_support(mesh: Any, depth: NDArray[Any], camera: Pinhole, camera2map: FloatArray,
                     xy: Sequence[float] | FloatArray, yaw: float = 0.0,
                     depth_scale: float = 1000.0, radius: float = 0.08) -> FloatArray:
    """object2map (4, 4) standing ``mesh`` upright at map ``xy`` on the horizontal surface
    that ``depth`` (seen from ``camera2map``) shows there (``support_height``)."""
    points = back_project(depth, camera, camera2map, depth_scale)
    return upright_pose(mesh, xy, support_height(points, xy, radius), yaw)
