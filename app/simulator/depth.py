"""Depth images of yawed boxes on a floor, ray-cast with numpy (no renderer needed).

Used by the lifting benchmark (``app.bench_lifting``) to make RGB-D frames of known
geometry, and cross-checked against open3d's ``RaycastingScene`` in the tests. A pixel
(u, v) is the ray through the pixel centre at those coordinates; its depth is the z of the
nearest hit in the camera's optical frame (x right, y down, z forward), and ``instance``
names what it hit: the box index, -1 for the floor, -2 for nothing.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.domain.geometry import box_corners
from app.domain.observations import Camera

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

FLOOR = -1
NOTHING = -2


@dataclass(frozen=True)
class Rendered:
    """``depth`` (H, W) float32 metres along the optical axis (0 = no hit) and
    ``instance`` (H, W) int32: the box hit, ``FLOOR`` or ``NOTHING``."""

    depth: NDArray[np.float32]
    instance: NDArray[np.int32]

    def depth_u16(self, depth_scale: float = 1000.0) -> NDArray[np.uint16]:
        """The depth as the contract's 16-bit image (value = metres × depth_scale)."""
        scaled = np.rint(self.depth.astype(np.float64) * depth_scale)
        return np.clip(scaled, 0, 65535).astype(np.uint16)

    def bboxes(self, n_boxes: int, min_pixels: int = 50) -> tuple[FloatArray, IntArray]:
        """Tight 2D boxes ``[u_min, v_min, u_max, v_max]`` (K, 2) of the boxes seen in at
        least ``min_pixels`` pixels, and their box indices (K,)."""
        v, u = np.nonzero(self.instance >= 0)
        ids = self.instance[v, u]
        counts = np.bincount(ids, minlength=n_boxes)
        seen = np.flatnonzero(counts >= min_pixels)
        out = np.zeros((seen.size, 4))
        for k, i in enumerate(seen):
            mine = ids == i
            out[k] = [u[mine].min(), v[mine].min(), u[mine].max() + 1, v[mine].max() + 1]
        return out, seen.astype(np.int64)


def kinect_noise(depth: NDArray[np.float32], rng: np.random.Generator,
                 dropout: float = 0.02, depth_scale: float = 1000.0) -> NDArray[np.uint16]:
    """A Kinect-like 16-bit depth image from a rendered one (H, W) metres: axial noise
    σ = 1.2 mm + 1.9 mm·(z − 0.4 m)² (Nguyen, Izadi and Lovell 2012), a share ``dropout``
    of readings missing, quantised to 1 / ``depth_scale`` metres."""
    noisy = np.zeros(depth.shape)
    hit = np.flatnonzero(depth > 0)
    z = depth.ravel()[hit].astype(np.float64)
    kept = rng.random(z.size) >= dropout
    sigma = 0.0012 + 0.0019 * (z[kept] - 0.4) ** 2
    noisy.ravel()[hit[kept]] = z[kept] + rng.normal(size=int(kept.sum())) * sigma
    return np.clip(np.rint(noisy * depth_scale), 0, 65535).astype(np.uint16)


@functools.cache
def pixel_rays(camera: Camera) -> FloatArray:
    """Ray directions (H·W, 3) in the optical frame with z = 1, row-major over (v, u);
    made once per camera (read-only: every render of a session shares them)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    rays = np.stack(
        [(u.ravel() - camera.cx) / camera.fx, (v.ravel() - camera.cy) / camera.fy,
         np.ones(u.size)], axis=1,
    )
    rays.flags.writeable = False
    return rays


def render_boxes(
    camera: Camera,
    camera2map: FloatArray,
    center: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    floor_z: float | None = 0.0,
) -> Rendered:
    """Ray-cast boxes (B, 3) / (B, 3) / (B,) (map frame, yaw about z) and the plane
    ``z = floor_z`` from the camera at ``camera2map`` (4, 4)."""
    rotation, eye = camera2map[:3, :3], camera2map[:3, 3]
    shape = (camera.height, camera.width)
    # t along a ray with z = 1 is the depth itself; per pixel (H, W, 3), map frame
    direction = (pixel_rays(camera) @ rotation.T).astype(np.float32).reshape(*shape, 3)
    best = np.full(shape, np.inf, np.float32)
    hit = np.full(shape, NOTHING, np.int32)
    if floor_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (floor_z - eye[2]) / direction[..., 2]
        t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
        hit[t < best] = FLOOR
        best = np.minimum(best, t)
    with np.errstate(divide="ignore"):
        inverse = 1.0 / direction  # ±inf along an axis the ray is parallel to
    # only the rays inside a box's projected outline (clipped to the near plane) can hit it
    # (nearest first, so that a box wholly behind what is drawn already is skipped)
    windows, nearest = clipped_windows(camera, camera2map, center, size, yaw)
    for b in np.argsort(nearest, kind="stable").tolist():
        u0, v0, u1, v1 = windows[b]
        if np.isnan(u0):
            continue
        window = (slice(max(int(v0) - 1, 0), min(int(np.ceil(v1)) + 1, camera.height)),
                  slice(max(int(u0) - 1, 0), min(int(np.ceil(u1)) + 1, camera.width)))
        if best[window].max() < nearest[b]:
            continue
        c, s = float(np.cos(yaw[b])), float(np.sin(yaw[b]))
        offset = eye - center[b]
        origin = (float(c * offset[0] + s * offset[1]), float(-s * offset[0] + c * offset[1]),
                  float(offset[2]))
        if s == 0.0 and c == 1.0:
            inv = (inverse[(*window, 0)], inverse[(*window, 1)])
        else:
            d = direction[window]
            with np.errstate(divide="ignore"):
                inv = (1.0 / (c * d[..., 0] + s * d[..., 1]),
                       1.0 / (-s * d[..., 0] + c * d[..., 1]))
        half = [0.5 * float(v) for v in size[b]]
        t_near: FloatArray | None = None
        t_far: FloatArray | None = None
        with np.errstate(invalid="ignore"):  # 0 · inf on a face's plane: no hit
            for axis, inv_axis in enumerate((*inv, inverse[(*window, 2)])):
                t1 = (-half[axis] - origin[axis]) * inv_axis
                t2 = (half[axis] - origin[axis]) * inv_axis
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                t_near = lo if t_near is None else np.maximum(t_near, lo)
                t_far = hi if t_far is None else np.minimum(t_far, hi)
            assert t_near is not None and t_far is not None
            closer = (t_near <= t_far) & (t_near > 0) & (t_near < best[window])
        best[window][closer] = t_near[closer]
        hit[window][closer] = b
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    return Rendered(depth, hit)


def scene_boxes(
    rng: np.random.Generator, n_boxes: int, *, area: float = 3.0
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``n_boxes`` household-sized boxes standing on the floor, not overlapping in (x, y):
    centres (B, 3), sizes (B, 3) and yaws (B,), within ``area`` metres of the origin."""
    centers: list[FloatArray] = []
    sizes: list[FloatArray] = []
    yaws: list[float] = []
    tries = 0
    while len(centers) < n_boxes and tries < 100 * n_boxes:
        tries += 1
        size = rng.uniform([0.08, 0.08, 0.08], [0.6, 0.6, 0.9])
        xy = rng.uniform(-area, area, 2)
        radius = 0.5 * np.hypot(size[0], size[1])
        if any(np.hypot(*(xy - c[:2])) < radius + 0.5 * np.hypot(s[0], s[1]) + 0.05
               for c, s in zip(centers, sizes, strict=True)):
            continue
        centers.append(np.array([xy[0], xy[1], 0.5 * size[2]]))
        sizes.append(size)
        yaws.append(float(rng.uniform(-np.pi, np.pi)))
    return np.array(centers).reshape(-1, 3), np.array(sizes).reshape(-1, 3), np.array(yaws)


_EDGES = np.array([(i, i | bit) for bit in (1, 2, 4) for i in range(8) if not i & bit])
NEAR = 1e-3


def clipped_windows(
    camera: Camera, camera2map: FloatArray, center: FloatArray, size: FloatArray,
    yaw: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Image windows (B, 4) ``[u_min, v_min, u_max, v_max]`` of boxes cut by the plane
    just in front of the camera: the projection of their corners in front of it and of
    their edges' crossings of it (a box around or beside the camera has a window too),
    clipped to the image; NaN for a box wholly behind the camera or outside the image.
    Also the boxes' nearest depth (B,) in front of the camera (inf: none)."""
    corners = box_corners(center, size, yaw)  # (B, 8, 3)
    cam = (corners - camera2map[:3, 3]) @ camera2map[:3, :3]
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (B, 12, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (NEAR - a[..., 2]) / (b[..., 2] - a[..., 2])
    crossing = (t > 0) & (t < 1)
    cut = a + np.where(crossing, t, 0.0)[..., None] * (b - a)
    points = np.concatenate([cam, cut], axis=1)  # (B, 20, 3)
    valid = np.concatenate([cam[..., 2] >= NEAR, crossing], axis=1)
    z = np.maximum(points[..., 2], NEAR)
    u = np.where(valid, camera.fx * points[..., 0] / z + camera.cx, np.nan)
    v = np.where(valid, camera.fy * points[..., 1] / z + camera.cy, np.nan)
    out = np.full((len(cam), 4), np.nan)
    seen = valid.any(axis=1)
    if seen.any():
        out[seen] = np.stack([np.nanmin(u[seen], axis=1), np.nanmin(v[seen], axis=1),
                              np.nanmax(u[seen], axis=1), np.nanmax(v[seen], axis=1)], axis=1)
    outside = (out[:, 2] < 0) | (out[:, 3] < 0) | (out[:, 0] > camera.width) | (
        out[:, 1] > camera.height)
    out = np.clip(out, 0, [camera.width, camera.height, camera.width, camera.height])
    out[outside] = np.nan
    nearest = np.where(valid, points[..., 2], np.inf).min(axis=1)
    return out, nearest

