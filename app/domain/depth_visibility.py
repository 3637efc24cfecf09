"""Occlusion-aware visibility from depth images (DESIGN.md principle 4; issue 3, item 3).

Seed 003 (section V-A) expects an object when it "is supposed to enter the frustum of the
camera"; without depth, ``visibility`` approximates what may stand in the way by the boxes
of other mapped objects and by lines of sight proven clear in the past. A depth image
says it directly: an object whose place is in view is *hidden* when the depth image
around its projected centre is clearly nearer than the object. A hidden object was not
observed, so it becomes ``unknown``, never ``missing``.

For one (object, frame) pair, with the object an oriented box in the map frame:

1. the centre projects into the image, in front of the camera (else ``OUTSIDE_IMAGE``);
2. its distance from the camera is within ``[min_range, max_range]`` (else
   ``OUT_OF_RANGE``);
3. in a window around the projected centre (about half the object's projected size,
   clamped to a few cells of the coarse depth grid, ``DepthGrid``), the share of cells
   whose depth is *clearly nearer* than the object's nearest face reaches
   ``hidden_fraction`` (else ``IN_VIEW``, or ``NO_DEPTH`` when the window has too few
   readings to say). "Clearly nearer" is nearer than the box's nearest point along the
   optical axis by more than ``noise_margin + noise_fraction · distance`` (0.1 m + 2 %):
   the object's own surface, its support and depth noise never hide it. Cells without a
   reading count as not nearer: missing depth is not evidence of an occluder.

Depth enters as a ``DepthGrid`` per frame: the median of the valid readings in blocks of
``cell × cell`` pixels (4 × 4 by default: 160 × 120 float16, 38 kB for a 640 × 480
frame; float16 resolves 2 mm at 4 m, far below the depth noise). It is made once per
frame, when the frame is read, so that the map update can keep the depth of thousands of
frames in memory instead of re-reading the images. ``grid_cell`` picks a coarser cell
for a session whose grids would not fit a memory budget (a 640 × 480 frame at cell 8 is
80 × 60, 9.6 kB: the angular resolution of a 320 × 240 frame at cell 4).

``observe_with_depth`` is ``visibility.observe`` for a session with depth: the frustum
and range test for every pair, this depth test in the frames that have depth, and
visibility's co-visibility and box-occluder rules in the frames that have none.

Frames: ``camera2map`` (F, 4, 4) maps the optical frame (x right, y down, z forward) to
the map frame (z up); boxes are ``center`` (N, 3), ``size`` (N, 3) metres and ``yaw``
(N,) radians about map z, as everywhere in ``app.domain``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.domain.geometry import ray_box_interval, to_box_frame
from app.domain.observations import Camera, Frames
from app.domain.visibility import (
    Occluders,
    Sightings,
    VisibilityParams,
    frustum_pairs,
    keep_covisible,
    remove_occluded,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# why a pair is (not) expected; IN_VIEW and NO_DEPTH are expected
IN_VIEW = 0  # in the image, in range, and the depth there does not hide it
NO_DEPTH = 1  # in the image and in range, too few depth readings to tell: expected
OUTSIDE_IMAGE = 2  # behind the camera or projects outside the image
OUT_OF_RANGE = 3  # nearer than min_range or farther than max_range
HIDDEN = 4  # the depth image is clearly nearer: something stands in front
REASON_NAMES = ("in_view", "no_depth", "outside_image", "out_of_range", "hidden")


class DepthVisibilityError(ValueError):
    """Depth grids or boxes of the wrong shape."""


@dataclass(frozen=True)
class DepthVisibilityParams:
    """Tunables of the depth test (metres, pixels, cells).

    ``cell`` pixels per side of a grid cell; a cell holds a reading when at least
    ``min_cell_valid`` of its pixels do. The window's half-width is ``window_scale``
    times the object's projected smallest half-extent, clamped to ``[min_window,
    max_window]`` cells. An object is hidden when at least ``hidden_fraction`` of the
    window's cells are nearer than its nearest face by ``noise_margin + noise_fraction ·
    distance``; a window with fewer than ``min_evidence`` of its cells holding a reading
    says nothing (``NO_DEPTH``).
    """

    cell: int = 4
    min_cell_valid: float = 0.5
    window_scale: float = 0.5
    min_window: int = 1
    max_window: int = 4
    noise_margin: float = 0.1
    noise_fraction: float = 0.02
    hidden_fraction: float = 0.5
    min_evidence: float = 0.5


GRID_BYTES = 2
"""Bytes a grid cell takes (float16)."""


def grid_cell(frames: int, width: int, height: int, budget_bytes: int,
              min_cell: int = DepthVisibilityParams().cell) -> int:
    """The finest cell (pixels, at least ``min_cell``) at which the grids of ``frames``
    frames of ``width`` × ``height`` pixels take at most ``budget_bytes`` together.

    A session's grids are held in memory through its map update: a budget bounds them
    whatever the session's length, and the cell grows with it, so a short session keeps
    the default resolution. The cell need not divide the image (``from_image`` pads);
    a budget too small for even one cell per frame gives the cell of a 1 × 1 grid.
    """
    if frames <= 0 or width <= 0 or height <= 0:
        return min_cell
    cell = min_cell
    largest = max(width, height, min_cell)
    while (cell < largest
           and frames * -(-width // cell) * -(-height // cell) * GRID_BYTES > budget_bytes):
        cell += 1
    return cell


@dataclass(frozen=True)
class DepthGrid:
    """A frame's depth at coarse resolution: ``depth`` (ceil(H / cell), ceil(W / cell))
    float16 metres along the optical axis, the median of each block's valid readings,
    NaN where fewer than ``min_cell_valid`` of its pixels hold one."""

    depth: NDArray[np.float16]
    cell: int

    @classmethod
    def from_image(
        cls,
        depth: NDArray[Any],
        depth_scale: float = 1000.0,
        params: DepthVisibilityParams = DepthVisibilityParams(),
    ) -> DepthGrid:
        """The grid of a depth image (H, W): integer (metres = value / depth_scale) or
        float metres; 0, NaN and negative values are no reading."""
        image = np.asarray(depth)
        if image.ndim != 2:
            raise DepthVisibilityError(f"a depth image must be (H, W), got {image.shape}")
        if np.issubdtype(image.dtype, np.integer):
            if not (np.isfinite(depth_scale) and depth_scale > 0):
                raise DepthVisibilityError(f"depth_scale must be positive, got {depth_scale}")
            z = image.astype(np.float32) / np.float32(depth_scale)
        else:
            z = image.astype(np.float32)
        with np.errstate(invalid="ignore"):
            z[~(z > 0) | np.isnan(z)] = np.inf  # no reading: sorts last
        cell = params.cell
        h, w = z.shape
        gh, gw = -(-h // cell), -(-w // cell)
        if (gh * cell, gw * cell) != (h, w):
            padded = np.full((gh * cell, gw * cell), np.inf, np.float32)
            padded[:h, :w] = z
            z = padded
        blocks = z.reshape(gh, cell, gw, cell).swapaxes(1, 2).reshape(gh * gw, cell * cell)
        blocks.sort(axis=1)
        count = np.count_nonzero(blocks < np.inf, axis=1)
        rows = np.arange(gh * gw)
        median = 0.5 * (blocks[rows, np.maximum((count - 1) // 2, 0)]
                        + blocks[rows, np.minimum(count // 2, cell * cell - 1)])
        median[count < params.min_cell_valid * cell * cell] = np.nan
        grid = median.reshape(gh, gw).astype(np.float16)
        return cls(grid, cell)


@dataclass(frozen=True)
class DepthGrids:
    """The grids of a session's F frames, ``depth`` (F, GH, GW) float16, NaN-padded; a
    frame without depth is all NaN (no evidence: its objects are never hidden)."""

    depth: NDArray[np.float16]
    cell: int

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def has_depth(self) -> BoolArray:
        """Frames (F,) with at least one reading: where the depth test applies; the
        others need the box-occluder and co-visibility rules of ``visibility``. Frames
        are tested a block at a time: a mask of a long session's grids at once would
        double their memory."""
        out = np.zeros(len(self), bool)
        step = max(1, (1 << 20) // max(1, int(np.prod(self.depth.shape[1:]))))
        for start in range(0, len(self), step):
            out[start:start + step] = ~np.isnan(self.depth[start:start + step]).all(axis=(1, 2))
        return out

    @classmethod
    def stack(cls, grids: Sequence[DepthGrid | None], cell: int | None = None) -> DepthGrids:
        """One grid per frame (None: no depth image); all grids share one ``cell``."""
        cells = {g.cell for g in grids if g is not None}
        if len(cells) > 1:
            raise DepthVisibilityError(f"depth grids of different cells: {sorted(cells)}")
        size = cells.pop() if cells else (cell or DepthVisibilityParams().cell)
        gh = max((g.depth.shape[0] for g in grids if g is not None), default=1)
        gw = max((g.depth.shape[1] for g in grids if g is not None), default=1)
        out = np.full((len(grids), gh, gw), np.nan, np.float16)
        for f, g in enumerate(grids):
            if g is not None:
                out[f, :g.depth.shape[0], :g.depth.shape[1]] = g.depth
        return cls(out, size)


@dataclass(frozen=True)
class DepthVisibility:
    """``expected`` (N, F): object i is expected in frame f; ``reason`` (N, F) int8, one
    of ``IN_VIEW``, ``NO_DEPTH`` (both expected), ``OUTSIDE_IMAGE``, ``OUT_OF_RANGE``,
    ``HIDDEN``."""

    expected: BoolArray
    reason: NDArray[np.int8]

    def sightings(self) -> Sightings:
        """The expected pairs as ``visibility.Sightings`` (frame, point), frame-major."""
        frame, point = np.nonzero(self.expected.T)
        return Sightings(frame.astype(np.int64), point.astype(np.int64))


def pair_reasons(
    frame: IntArray,
    point: IntArray,
    center: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    frames: Frames,
    cameras: Sequence[Camera],
    grids: DepthGrids,
    params: DepthVisibilityParams = DepthVisibilityParams(),
    chunk: int = 16_384,
) -> NDArray[np.int8]:
    """Why each (frame, object) pair (K,) is expected or not (see the module docstring).

    ``frame`` (K,) indexes ``frames`` and ``grids``; ``point`` (K,) indexes the boxes
    ``center`` (N, 3), ``size`` (N, 3), ``yaw`` (N,). Returns (K,) int8 reasons. Pairs
    are processed ``chunk`` at a time to bound memory.
    """
    frame = np.asarray(frame, dtype=np.int64).reshape(-1)
    point = np.asarray(point, dtype=np.int64).reshape(-1)
    if frame.shape != point.shape:
        raise DepthVisibilityError("frame and point must have the same length")
    if len(grids) != len(frames):
        raise DepthVisibilityError(f"{len(grids)} depth grids for {len(frames)} frames")
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    out = np.empty(frame.size, np.int8)
    intrinsics = np.array(
        [[c.fx, c.fy, c.cx, c.cy, c.width, c.height, c.min_range, c.max_range]
         for c in cameras]
    ).reshape(-1, 8)
    for start in range(0, frame.size, chunk):
        stop = min(start + chunk, frame.size)
        out[start:stop] = _reasons(
            frame[start:stop], point[start:stop], center, size, yaw, frames, intrinsics,
            grids, params,
        )
    return out


def _reasons(
    frame: IntArray,
    point: IntArray,
    center: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    frames: Frames,
    intrinsics: FloatArray,
    grids: DepthGrids,
    params: DepthVisibilityParams,
) -> NDArray[np.int8]:
    camera2map = frames.camera2map[frame]
    rotation = camera2map[:, :3, :3]
    offset = center[point] - camera2map[:, :3, 3]
    in_camera = np.einsum("kji,kj->ki", rotation, offset)  # R^T (c - t)
    fx, fy, cx, cy, width, height, near, far = intrinsics[frames.camera[frame]].T
    z = in_camera[:, 2]
    distance = np.linalg.norm(offset, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * in_camera[:, 0] / z + cx
        v = fy * in_camera[:, 1] / z + cy
    inside = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    in_range = (distance >= near) & (distance <= far)
    reason = np.where(inside, np.where(in_range, IN_VIEW, OUT_OF_RANGE), OUTSIDE_IMAGE)
    test = np.flatnonzero(inside & in_range)
    if test.size == 0:
        return reason.astype(np.int8)
    # the box's nearest point along the optical axis: z minus its support along that axis
    half = 0.5 * size[point[test]]
    forward = rotation[test, :, 2]  # the camera's z axis in the map frame
    c, s = np.cos(yaw[point[test]]), np.sin(yaw[point[test]])
    reach = (half[:, 0] * np.abs(forward[:, 0] * c + forward[:, 1] * s)
             + half[:, 1] * np.abs(-forward[:, 0] * s + forward[:, 1] * c)
             + half[:, 2] * np.abs(forward[:, 2]))
    zt = z[test]
    tolerance = params.noise_margin + params.noise_fraction * distance[test]
    threshold = zt - reach - tolerance
    # window: about half the object's projected smallest half-extent, in cells
    cell = grids.cell
    projected = fx[test] * half.min(axis=1) / zt
    radius = np.clip(np.floor(params.window_scale * projected / cell),
                     params.min_window, params.max_window).astype(np.int64)
    gu = np.floor(u[test] / cell).astype(np.int64)
    gv = np.floor(v[test] / cell).astype(np.int64)
    gh, gw = grids.depth.shape[1:]
    box = _BoxRays(rotation[test], camera2map[test, :3, 3], center[point[test]], half,
                   yaw[point[test]], fx[test], fy[test], cx[test], cy[test])
    verdict = np.empty(test.size, np.int8)
    for r in np.unique(radius).tolist():  # a few window sizes: one gather each
        mine = np.flatnonzero(radius == r)
        span = np.arange(-r, r + 1)
        cu = gu[mine, None] + np.tile(span, span.size)[None, :]
        cv = gv[mine, None] + np.repeat(span, span.size)[None, :]
        on_grid = (cu >= 0) & (cu < gw) & (cv >= 0) & (cv < gh)
        values = grids.depth[frame[test[mine]][:, None], np.clip(cv, 0, gh - 1),
                             np.clip(cu, 0, gw - 1)].astype(np.float32)
        values[~on_grid] = np.nan
        cells = on_grid.sum(axis=1)
        readings = np.count_nonzero(~np.isnan(values), axis=1)
        # where a cell's line of sight passes through the box, the object's own surface
        # cannot be nearer than where that line enters it; elsewhere (the window's edge
        # beside a small object) the box's nearest point bounds it. Entries lie between
        # the box's nearest and farthest depth, so only windows with readings between
        # those bounds, and a verdict they could change, need the ray-box test
        need = params.hidden_fraction * cells
        with np.errstate(invalid="ignore"):
            surely = values < threshold[mine, None]
            maybe = ~surely & (values < (zt + reach - tolerance)[mine, None])
        nearer = np.count_nonzero(surely, axis=1)
        open_ = np.flatnonzero((nearer < need) & (nearer + maybe.sum(axis=1) >= need))
        if open_.size:
            rows = mine[open_]
            entry = box.entry(rows, (cu[open_] + 0.5) * cell - 0.5,
                              (cv[open_] + 0.5) * cell - 0.5)
            limit = np.where(np.isnan(entry), threshold[rows, None],
                             entry - tolerance[rows, None])
            with np.errstate(invalid="ignore"):
                nearer[open_] = np.count_nonzero(values[open_] < limit, axis=1)
        hidden = (nearer >= need) & (nearer > 0)
        silent = readings < params.min_evidence * cells
        verdict[mine] = np.where(hidden, HIDDEN, np.where(silent, NO_DEPTH, IN_VIEW))
    reason[test] = verdict
    return reason.astype(np.int8)


@dataclass(frozen=True)
class _BoxRays:
    """The pairs' cameras and boxes, for the depth at which pixel rays enter the box."""

    rotation: FloatArray  # (K, 3, 3) camera to map
    eye: FloatArray  # (K, 3)
    center: FloatArray  # (K, 3)
    half: FloatArray  # (K, 3)
    yaw: FloatArray  # (K,)
    fx: FloatArray
    fy: FloatArray
    cx: FloatArray
    cy: FloatArray

    def entry(self, rows: IntArray, u: FloatArray, v: FloatArray) -> FloatArray:
        """Optical depth (rows, C) at which the ray through pixel (u, v) enters pair
        ``rows``' box (slab test), 0 from inside it, NaN where the ray misses it."""
        ray = np.stack([(u - self.cx[rows, None]) / self.fx[rows, None],
                        (v - self.cy[rows, None]) / self.fy[rows, None],
                        np.ones_like(u)], axis=-1)  # z = 1: t along the ray is the depth
        direction = np.einsum("kij,kcj->kci", self.rotation[rows], ray)
        yaw = self.yaw[rows]
        origin = to_box_frame(self.eye[rows] - self.center[rows], yaw)[:, None, :]
        local = to_box_frame(direction, yaw[:, None])
        t_near, t_far = ray_box_interval(origin, local, self.half[rows, None, :])
        hit = (t_near <= t_far) & (t_far > 0)
        out: FloatArray = np.where(hit, np.maximum(t_near, 0.0), np.nan)
        return out


def expected_in_frames(
    center: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    frames: Frames,
    cameras: Sequence[Camera],
    grids: DepthGrids,
    params: DepthVisibilityParams = DepthVisibilityParams(),
) -> DepthVisibility:
    """Expected objects × frames with depth: (N, F) ``expected`` and ``reason``.

    ``center``, ``size`` (N, 3) and ``yaw`` (N,) are map-frame boxes; ``frames`` (F
    frames) with ``cameras``; ``grids`` the frames' depth (F grids). Vectorised over all
    pairs (in chunks of frames to bound memory).
    """
    n, f = len(np.asarray(center).reshape(-1, 3)), len(frames)
    reason = np.empty((n, f), np.int8)
    step = max(1, 262_144 // max(n, 1))
    for start in range(0, f, step):
        stop = min(start + step, f)
        frame = np.repeat(np.arange(start, stop, dtype=np.int64), n)
        point = np.tile(np.arange(n, dtype=np.int64), stop - start)
        reason[:, start:stop] = pair_reasons(
            frame, point, center, size, yaw, frames, cameras, grids, params
        ).reshape(stop - start, n).T
    return DepthVisibility(reason <= NO_DEPTH, reason)


def remove_hidden(
    sightings: Sightings,
    center: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    frames: Frames,
    cameras: Sequence[Camera],
    grids: DepthGrids,
    params: DepthVisibilityParams = DepthVisibilityParams(),
) -> Sightings:
    """Drop the frame-point pairs that the depth image shows hidden (``HIDDEN``).

    The companion of ``visibility.remove_occluded`` for frames with depth: ``sightings``
    come from ``visibility.frustum_pairs`` (or ``observe``) over the points ``center``
    (N, 3), whose boxes are ``size`` (N, 3) and ``yaw`` (N,). Pairs outside the image or
    range are left to the frustum test that made them; frames without depth (all-NaN
    grids) hide nothing.
    """
    if len(sightings.frame) == 0:
        return sightings
    reason = pair_reasons(sightings.frame, sightings.point, center, size, yaw, frames,
                          cameras, grids, params)
    keep = reason != HIDDEN
    return Sightings(sightings.frame[keep], sightings.point[keep])


def observe_with_depth(
    points: FloatArray,
    size: FloatArray,
    yaw: FloatArray,
    point_owner: IntArray,
    observers: FloatArray,
    frames: Frames,
    cameras: tuple[Camera, ...],
    occluders: Occluders,
    params: VisibilityParams,
    grids: DepthGrids | None,
    depth_params: DepthVisibilityParams = DepthVisibilityParams(),
) -> Sightings:
    """``visibility.observe`` for sessions with depth: the frame-point pairs in which the
    session observed the point's place, (frame, point) sorted.

    The arguments are those of ``visibility.observe`` plus the boxes' ``size`` (N, 3) and
    ``yaw`` (N,) and the session's ``grids`` (one per frame, or None). The frustum and
    range test applies to every pair; in frames with depth (``grids.has_depth``) the
    depth test decides what hides a point, which sees walls and whatever stands in the
    way; in frames without, the rules of ``visibility`` stay (co-visibility with a past
    line of sight, occlusion by boxes). Without grids this is ``visibility.observe``.
    """
    sightings = frustum_pairs(points, frames, cameras)
    if grids is not None:
        if len(grids) != len(frames):
            raise DepthVisibilityError(f"{len(grids)} depth grids for {len(frames)} frames")
        with_depth = grids.has_depth[sightings.frame]
    else:
        with_depth = np.zeros(len(sightings.frame), bool)
    seen_by_depth = Sightings(sightings.frame[with_depth], sightings.point[with_depth])
    if grids is not None:
        seen_by_depth = remove_hidden(seen_by_depth, points, size, yaw, frames, cameras, grids,
                                      depth_params)
    rest = Sightings(sightings.frame[~with_depth], sightings.point[~with_depth])
    rest = keep_covisible(rest, points, observers, frames, params)
    rest = remove_occluded(rest, points, point_owner, frames, occluders,
                           params.occluder_margin)
    frame = np.concatenate([seen_by_depth.frame, rest.frame])
    point = np.concatenate([seen_by_depth.point, rest.point])
    order = np.lexsort((point, frame))
    return Sightings(frame[order], point[order])
