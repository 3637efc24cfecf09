"""A session's depth frames fused into a surface point cloud plus the space it observed.

Both seed papers compare reconstructions, not single frames: *Robust and Efficient Object
Change Detection by Combining Global Semantic Information and Local Geometric
Verification* (seed 004, section III) differences a reconstruction of each observation
against the reference one, and *Object Persistence in 3D for Home Robots* (seed 001,
section III-A) registers the clouds of each visit and differences occupied voxels.

``reconstruct`` integrates the frames into a TSDF (open3d's tensor ``VoxelBlockGrid``;
the legacy ``ScalableTSDFVolume`` of open3d 0.20 integrates nothing), one frame at a time
so a multi-gigabyte session streams in bounded memory, and extracts its zero crossing as
points with normals. Besides the surface it keeps the *observed space* on a coarser grid,
so that "this is not there" (a ray passed through) stays different from "this was not
looked at": a reference object is missing only where the session observed free space.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterable, Sized
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.geometry.open3d_import import open3d

FloatArray = NDArray[np.float64]
KeyArray = NDArray[np.int64]

# cell_keys packing: 21 bits per axis, signed cell index + 2^20, x in the high bits
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
_FORMAT = 2
_RAY_CHUNK = 1024


@dataclass(frozen=True)
class DepthFrame:
    """One depth frame: ``depth`` (H, W) float32 metres along the optical axis, 0 = no
    reading; pinhole intrinsics; ``camera2map`` (4, 4) T_map_camera with the optical frame
    (x right, y down, z forward) and the map's z up."""

    depth: NDArray[np.float32]
    fx: float
    fy: float
    cx: float
    cy: float
    camera2map: FloatArray


@dataclass(frozen=True)
class ReconstructionParams:
    """TSDF and observed-space settings.

    ``voxel_size`` 2 cm and ``frame_stride`` 1 reconstruct a 300-frame 640 × 480 patrol of
    a 5 m room in about 11 s on 2 cores (``app.bench_geometry``, goal 30 s; 3 cm: 9 s and
    a quarter less accurate). The truncation is ``trunc_voxel_multiplier`` voxels (4: 8 cm
    at 2 cm; open3d's default of 8 blurred thin geometry and corners, doubling the 95th
    percentile error in the benchmark room).
    Surface points are those voxels' zero crossings seen with at least
    ``weight_threshold`` frames of weight, then voxel-downsampled to one point per
    ``point_spacing`` (default: the voxel size, which is the TSDF's resolution anyway).
    The observed space is a grid of ``observed_cell`` metres marked by rays through every
    ``observed_pixel_stride``-th pixel (in both image directions).
    """

    voxel_size: float = 0.02
    block_resolution: int = 8
    block_count: int = 4_000
    trunc_voxel_multiplier: float = 4.0
    depth_min: float = 0.3
    depth_max: float = 4.0
    frame_stride: int = 1
    weight_threshold: float = 2.0
    point_spacing: float | None = None
    observed_cell: float = 0.05
    observed_pixel_stride: int = 8


def cell_keys(xyz: NDArray[np.floating[Any]], cell: float) -> KeyArray:
    """One int64 key per point (N, 3): the cell indices i = floor(x / cell) of the three
    axes, each offset by 2^20 and packed into 21 bits (x in bits 42–62, y in 21–41, z in
    0–20). Indices must lie in [−2^20, 2^20) — ±52 km at 5 cm cells; ``ValueError``
    otherwise. Sorting keys sorts cells by (x, y, z)."""
    index = np.floor(np.asarray(xyz, np.float64).reshape(-1, 3) / cell).astype(np.int64)
    if index.size and (index.min() < -_OFFSET or index.max() >= _OFFSET):
        raise ValueError(f"cell index out of the ±2^20 key range (cell {cell} m)")
    shifted = index + _OFFSET
    return (shifted[:, 0] << (2 * _BITS)) | (shifted[:, 1] << _BITS) | shifted[:, 2]


def cell_centers(keys: KeyArray, cell: float) -> FloatArray:
    """The centres (N, 3) of the cells of ``keys`` (the inverse of ``cell_keys``)."""
    keys = np.asarray(keys, np.int64)
    index = np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK],
                     axis=1) - _OFFSET
    return (index + 0.5) * cell


def _contains(sorted_keys: KeyArray, xyz: NDArray[np.floating[Any]], cell: float
              ) -> NDArray[np.bool_]:
    """Which points fall in a cell of ``sorted_keys``; points beyond the key range: no."""
    points = np.asarray(xyz, np.float64).reshape(-1, 3)
    index = np.floor(points / cell)
    inside = np.all((index >= -_OFFSET) & (index < _OFFSET), axis=1)
    out = np.zeros(len(points), bool)
    if sorted_keys.size and inside.any():
        keys = cell_keys(points[inside], cell)
        at = np.minimum(np.searchsorted(sorted_keys, keys), sorted_keys.size - 1)
        out[inside] = sorted_keys[at] == keys
    return out


@dataclass(frozen=True)
class Reconstruction:
    """A session's surface points and normals (N, 3) float32 in the map frame, and its
    observed space on a grid of ``observed_cell`` metres: ``observed`` the sorted unique
    keys (``cell_keys``) of cells a ray passed through or ended in, ``occupied`` those a
    ray ended in; ``frames`` the number of frames integrated. ``cameras`` (F, 4, 4) are
    those frames' T_map_camera, ``intrinsics`` (F, 6) their fx, fy, cx, cy, width and
    height, and ``depth_range`` the readings used: what ``line_of_sight`` needs to tell
    whether the session could see a place."""

    points: NDArray[np.float32]
    normals: NDArray[np.float32]
    observed_cell: float
    observed: KeyArray
    occupied: KeyArray
    frames: int
    cameras: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    intrinsics: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    depth_range: tuple[float, float] = (0.3, 4.0)

    def __len__(self) -> int:
        return len(self.points)

    def is_observed(self, xyz: NDArray[np.floating[Any]]) -> NDArray[np.bool_]:
        """Which points (M, 3) lie in space the session observed (free or occupied)."""
        return _contains(self.observed, xyz, self.observed_cell)

    def is_occupied(self, xyz: NDArray[np.floating[Any]]) -> NDArray[np.bool_]:
        """Which points (M, 3) lie in a cell where a depth reading ended."""
        return _contains(self.occupied, xyz, self.observed_cell)

    def to_bytes(self) -> bytes:
        """A compressed ``.npz`` (no pickle) that ``from_bytes`` reads back."""
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer, format=np.int64(_FORMAT), points=self.points, normals=self.normals,
            observed_cell=np.float64(self.observed_cell), observed=self.observed,
            occupied=self.occupied, frames=np.int64(self.frames), cameras=self.cameras,
            intrinsics=self.intrinsics, depth_range=np.array(self.depth_range),
        )
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Reconstruction:
        """The reconstruction written by ``to_bytes``; ``ValueError`` if it is not one."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                if int(npz["format"]) != _FORMAT:
                    raise ValueError(f"unknown reconstruction format {int(npz['format'])}")
                return cls(
                    points=np.asarray(npz["points"], np.float32).reshape(-1, 3),
                    normals=np.asarray(npz["normals"], np.float32).reshape(-1, 3),
                    observed_cell=float(npz["observed_cell"]),
                    observed=np.asarray(npz["observed"], np.int64),
                    occupied=np.asarray(npz["occupied"], np.int64),
                    frames=int(npz["frames"]),
                    cameras=np.asarray(npz["cameras"], np.float64).reshape(-1, 4, 4),
                    intrinsics=np.asarray(npz["intrinsics"], np.float64).reshape(-1, 6),
                    depth_range=(float(npz["depth_range"][0]), float(npz["depth_range"][1])),
                )
        except (OSError, KeyError, EOFError) as error:
            raise ValueError(f"not a reconstruction: {error}") from error


def empty_reconstruction(observed_cell: float = 0.05) -> Reconstruction:
    """A reconstruction with no points and no observed space."""
    none = np.zeros((0, 3), np.float32)
    keys = np.zeros(0, np.int64)
    return Reconstruction(none, none, observed_cell, keys, keys, 0)


def ray_cells(frame: DepthFrame, params: ReconstructionParams) -> tuple[KeyArray, KeyArray]:
    """The observed-space cells of one frame: (free, occupied) sorted unique keys.

    Every ``observed_pixel_stride``-th pixel (both directions) with a reading in
    [depth_min, depth_max] casts a ray from the camera; samples every ``observed_cell``
    along it, short of the measured point's cell, mark cells free, and the cell of the
    measured point is occupied. Pixels without a reading mark nothing, and nothing beyond
    a reading is marked: what lies behind a surface was not observed.
    """
    stride, cell = params.observed_pixel_stride, params.observed_cell
    depth = frame.depth[stride // 2::stride, stride // 2::stride].astype(np.float64)
    v, u = np.mgrid[stride // 2:frame.depth.shape[0]:stride,
                    stride // 2:frame.depth.shape[1]:stride]
    valid = (depth >= params.depth_min) & (depth <= params.depth_max)
    z = depth[valid]
    if z.size == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty
    rays = np.stack([(u[valid] - frame.cx) / frame.fx, (v[valid] - frame.cy) / frame.fy,
                     np.ones(z.size)], axis=1)
    rotation, origin = frame.camera2map[:3, :3], frame.camera2map[:3, 3]
    direction = rays @ rotation.T                       # map frame, optical-axis part 1
    end = origin + z[:, None] * direction
    length = z * np.linalg.norm(direction, axis=1)     # metres from camera to the reading
    unit = direction / (length / z)[:, None]
    # a dense box of cells over the frame's rays (they span at most 2 × depth_max per
    # axis), one cell wider on every side than their bounds so that rounding stays inside
    low = np.floor(np.minimum(origin, end.min(axis=0)) / cell).astype(np.int64) - 1
    shape = np.floor(np.maximum(origin, end.max(axis=0)) / cell).astype(np.int64) - low + 2
    # ray r samples k = 0 .. n_r - 1 cells along it, stopping a cell short of its reading;
    # _RAY_CHUNK rays at a time into one box, so the samples' arrays stay a few MB
    count = np.maximum(np.ceil(length / cell).astype(np.int64) - 1, 0)
    start = (origin / cell - low).astype(np.float32)
    unit32 = unit.astype(np.float32)
    free_box = np.zeros(int(np.prod(shape)), bool)
    for first in range(0, z.size, _RAY_CHUNK):
        n = count[first:first + _RAY_CHUNK]
        ray = np.repeat(np.arange(n.size), n)
        k = np.arange(ray.size) - np.repeat(np.cumsum(n) - n, n)
        local = start + unit32[first:first + _RAY_CHUNK][ray] * k.astype(np.float32)[:, None]
        _set(free_box, local.astype(np.int32), shape)
    occupied = _mark((np.floor(end / cell).astype(np.int64) - low).astype(np.int32), shape, low)
    return _keys(free_box, shape, low), occupied


def _mark(local: NDArray[np.int32], shape: NDArray[np.int64], low: NDArray[np.int64]
          ) -> KeyArray:
    """Sorted unique keys of cells given by indices (N, 3) local to a box of ``shape``
    cells starting at cell ``low`` (all inside it): marked in a dense boolean box (no
    sort); row-major order over (x, y, z) is the key order."""
    box = np.zeros(int(np.prod(shape)), bool)
    _set(box, local, shape)
    return _keys(box, shape, low)


def _set(box: NDArray[np.bool_], local: NDArray[np.int32], shape: NDArray[np.int64]) -> None:
    """Mark the cells of indices (N, 3) local to the dense, flattened ``box``."""
    sy, sz = int(shape[1]), int(shape[2])
    box[local[:, 0].astype(np.int64) * (sy * sz) + local[:, 1] * sz + local[:, 2]] = True


def _keys(box: NDArray[np.bool_], shape: NDArray[np.int64], low: NDArray[np.int64]
          ) -> KeyArray:
    """The sorted keys of the cells marked in ``box`` (row-major over x, y, z: key order)."""
    flat = np.flatnonzero(box)
    yz = shape[1] * shape[2]
    cells = np.stack([flat // yz, (flat // shape[2]) % shape[1], flat % shape[2]], axis=1)
    shifted = cells + low + _OFFSET
    if shifted.size and (shifted.min() < 0 or shifted.max() > _MASK):
        raise ValueError("cell index out of the ±2^20 key range")
    return (shifted[:, 0] << (2 * _BITS)) | (shifted[:, 1] << _BITS) | shifted[:, 2]


class _KeySet:
    """A growing set of int64 keys kept as one sorted unique array: each frame's sorted
    unique keys are looked up (binary search) and only the new ones inserted, so a frame
    costs a lookup and a copy, never a re-sort of the whole set."""

    def __init__(self) -> None:
        self.keys = np.zeros(0, np.int64)

    def add(self, fresh: KeyArray) -> None:
        """Add sorted unique ``fresh`` keys."""
        at = np.searchsorted(self.keys, fresh)
        known = np.zeros(fresh.size, bool)
        if self.keys.size:
            known = self.keys[np.minimum(at, self.keys.size - 1)] == fresh
        if not known.all():
            self.keys = np.insert(self.keys, at[~known], fresh[~known])


def reconstruct(
    frames: Iterable[DepthFrame],
    params: ReconstructionParams = ReconstructionParams(),
    progress: Callable[[float], None] | None = None,
    total: int | None = None,
) -> Reconstruction:
    """Fuse ``frames`` (consumed one at a time; a generator is fine) into a surface cloud
    and the observed space. Every ``frame_stride``-th frame is integrated. ``progress``
    gets the share of frames consumed (0..1) after each frame when the number of frames
    is known (``total``, or ``len(frames)``), and 1.0 at the end in any case."""
    o3d = open3d()
    if total is None and isinstance(frames, Sized):
        total = len(frames)
    device = o3d.core.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        ("tsdf", "weight"), (o3d.core.float32, o3d.core.float32), ((1), (1)),
        params.voxel_size, params.block_resolution, params.block_count, device,
    )
    free, occupied = _KeySet(), _KeySet()
    integrated = 0
    cameras: list[FloatArray] = []
    intrinsics: list[list[float]] = []
    for index, frame in enumerate(frames):
        if index % params.frame_stride == 0:
            _integrate(o3d, grid, frame, params)
            cameras.append(np.asarray(frame.camera2map, np.float64))
            intrinsics.append([frame.fx, frame.fy, frame.cx, frame.cy,
                               float(frame.depth.shape[1]), float(frame.depth.shape[0])])
            cells_free, cells_occupied = ray_cells(frame, params)
            free.add(cells_free)
            occupied.add(cells_occupied)
            integrated += 1
        if progress is not None and total:
            progress(min(1.0, (index + 1) / total))
    # the grid goes before the cloud is thinned out: the down-sampling's hash map costs
    # about as much as the grid itself (70 MB for 355 k points), and both at once were the
    # step's peak memory (issue 3 item 8)
    cloud = _zero_crossings(grid, params) if integrated else None
    del grid
    points, normals = _thinned(cloud, params)
    del cloud
    occupied_keys = occupied.keys
    if progress is not None:
        progress(1.0)
    return Reconstruction(
        points=points, normals=normals, observed_cell=params.observed_cell,
        observed=np.union1d(free.keys, occupied_keys), occupied=occupied_keys,
        frames=integrated, cameras=np.array(cameras).reshape(-1, 4, 4),
        intrinsics=np.array(intrinsics, np.float64).reshape(-1, 6),
        depth_range=(params.depth_min, params.depth_max),
    )


def _integrate(o3d: Any, grid: Any, frame: DepthFrame, params: ReconstructionParams) -> None:
    """Integrate one frame; readings outside [depth_min, depth_max] are dropped."""
    depth = np.ascontiguousarray(frame.depth, np.float32)
    depth = np.where((depth >= params.depth_min) & (depth <= params.depth_max), depth, 0.0
                     ).astype(np.float32)
    if not depth.any():
        return
    image = o3d.t.geometry.Image(o3d.core.Tensor(depth))
    intrinsic = o3d.core.Tensor(np.array(
        [[frame.fx, 0.0, frame.cx], [0.0, frame.fy, frame.cy], [0.0, 0.0, 1.0]]))
    extrinsic = o3d.core.Tensor(np.linalg.inv(np.asarray(frame.camera2map, np.float64)))
    blocks = grid.compute_unique_block_coordinates(
        image, intrinsic, extrinsic, 1.0, params.depth_max, params.trunc_voxel_multiplier)
    grid.integrate(blocks, image, intrinsic, extrinsic, 1.0, params.depth_max,
                   params.trunc_voxel_multiplier)


def _zero_crossings(grid: Any, params: ReconstructionParams) -> Any:
    """The TSDF's zero-crossing points with normals (an open3d tensor point cloud), or
    None when no voxel is seen often enough."""
    if grid.hashmap().size() == 0:
        return None
    try:
        cloud = grid.extract_point_cloud(params.weight_threshold)
    except RuntimeError as error:
        # open3d 0.20 fails instead of returning an empty cloud when no voxel passes
        if "shape {0}" not in str(error):
            raise
        return None
    return None if cloud.is_empty() else cloud


def _thinned(cloud: Any, params: ReconstructionParams
             ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``cloud``'s points and unit normals, one per ``point_spacing`` (none for None)."""
    if cloud is None:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    cloud = cloud.voxel_down_sample(params.point_spacing or params.voxel_size)
    points = cloud.point.positions.numpy().astype(np.float32)
    if "normals" in cloud.point:
        normals = cloud.point.normals.numpy().astype(np.float32)
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
    else:
        legacy = cloud.to_legacy()
        legacy.estimate_normals()
        normals = np.asarray(legacy.normals, np.float32)
    return points, normals
