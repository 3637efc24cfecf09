"""Which places a session observed: camera frustum, trusted range, occlusion, co-visibility.

Seed 003 (section V-A) calls an object *expected* when "it was already mapped from the
current robot pose and it is supposed to enter the frustum of the camera". We keep both
halves of that sentence:

* frustum and range: the point projects into the image and lies within the camera's
  ``[min_range, max_range]``;
* occlusion by the boxes of other objects (a sofa in front of a cup), used when the
  session has no depth; a box that contains the target (the object itself, its support)
  never hides it. ``map_update`` passes only the boxes that arrived in this session: a
  line of sight proven clear by an earlier detection was clear of what stood there then;
* co-visibility, our form of "mapped from the current pose": a detection of the object
  from camera centre b proves the segment object→b clear of walls. The line of sight from
  a camera c is trusted only when c lies within ``sight_radius`` of such a proven segment
  (a thin tube around a past line of sight, which includes standing near a past
  viewpoint). Without depth the service cannot see walls, and a looser rule (any camera
  near a past viewpoint, or any direction within some angle of a past one) looks through
  the wall next to a door; this one keeps an object in the next room `unknown` instead of
  reporting it `missing` (DESIGN.md principle 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.geometry import ball_pairs, points_in_boxes, segments_hit_boxes
from app.domain.observations import Camera, Frames

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
_PAIR_CHUNK = 8192
MAX_OBSERVERS = 12
"""The most camera centres kept per place (an observer set, ``keep_covisible``)."""


@dataclass(frozen=True)
class VisibilityParams:
    """Tunables of the visibility model (metres, degrees)."""

    sight_radius: float = 0.3
    occluder_min_size: float = 0.4
    occluder_shrink: float = 0.85
    occluder_margin: float = 0.1
    use_covisibility: bool = True


@dataclass(frozen=True)
class Occluders:
    """Boxes that block the line of sight: large mapped objects, (M, 3) / (M,) arrays."""

    owner: IntArray
    center: FloatArray
    size: FloatArray
    yaw: FloatArray

    @classmethod
    def none(cls) -> Occluders:
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    @classmethod
    def from_boxes(
        cls,
        owner: IntArray,
        center: FloatArray,
        size: FloatArray,
        yaw: FloatArray,
        params: VisibilityParams,
    ) -> Occluders:
        """Keep the boxes big enough to hide something, shrunk to stay on the safe side."""
        big = np.sort(size, axis=1)[:, 1] >= params.occluder_min_size
        return cls(owner[big], center[big], size[big] * params.occluder_shrink, yaw[big])


@dataclass(frozen=True)
class Sightings:
    """Frame-point pairs where the point was in view: ``frame`` and ``point`` (K,)."""

    frame: IntArray
    point: IntArray

    def counts(self, n_points: int) -> IntArray:
        """Number of frames that observed each point, (n_points,)."""
        return np.bincount(self.point, minlength=n_points).astype(np.int64)


def frustum_pairs(points: FloatArray, frames: Frames, cameras: tuple[Camera, ...]) -> Sightings:
    """Frame-point pairs with the point inside the image and within the trusted range."""
    if len(points) == 0 or len(frames) == 0:
        return Sightings(np.zeros(0, np.int64), np.zeros(0, np.int64))
    max_range = np.array([cameras[c].max_range for c in frames.camera])
    frame, point = ball_pairs(cKDTree(points), frames.positions, max_range)
    if frame.size == 0:
        return Sightings(frame, point)
    camera2map = frames.camera2map[frame]
    offset = points[point] - camera2map[:, :3, 3]
    in_camera = np.einsum("kji,kj->ki", camera2map[:, :3, :3], offset)
    intr = np.array(
        [[c.fx, c.fy, c.cx, c.cy, c.width, c.height, c.min_range, c.max_range] for c in cameras]
    )[frames.camera[frame]]
    z = in_camera[:, 2]
    distance = np.linalg.norm(offset, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr[:, 0] * in_camera[:, 0] / z + intr[:, 2]
        v = intr[:, 1] * in_camera[:, 1] / z + intr[:, 3]
    keep = (
        (z > 0)
        & (u >= 0) & (u < intr[:, 4])
        & (v >= 0) & (v < intr[:, 5])
        & (distance >= intr[:, 6]) & (distance <= intr[:, 7])
    )
    return Sightings(frame[keep], point[keep])


def remove_occluded(
    sightings: Sightings,
    points: FloatArray,
    point_owner: IntArray,
    frames: Frames,
    occluders: Occluders,
    margin: float = 0.1,
) -> Sightings:
    """Drop pairs whose line of sight crosses the box of another object first.

    Boxes that contain the target point (grown by ``margin`` metres on every side) are
    ignored: they belong to the object itself or to one that stands under or around it.
    """
    if len(occluders.owner) == 0 or len(sightings.frame) == 0:
        return sightings
    starts = frames.positions[sightings.frame]
    ends = points[sightings.point]
    mid = 0.5 * (starts + ends)
    reach = 0.5 * np.linalg.norm(ends - starts, axis=1)
    occluder_radius = 0.5 * np.linalg.norm(occluders.size, axis=1)
    pair, occ = ball_pairs(cKDTree(occluders.center), mid, reach + occluder_radius.max())
    if pair.size == 0:
        return sightings
    other = occluders.owner[occ] != point_owner[sightings.point[pair]]
    pair, occ = pair[other], occ[other]
    # a box around the target is the object itself (or a duplicate of it, or its support):
    # it cannot hide it
    around = points_in_boxes(
        ends[pair], occluders.center[occ], occluders.size[occ] + 2.0 * margin, occluders.yaw[occ]
    )
    pair, occ = pair[~around], occ[~around]
    hit = segments_hit_boxes(
        starts[pair], ends[pair], occluders.center[occ], occluders.size[occ], occluders.yaw[occ]
    )
    blocked = np.zeros(len(sightings.frame), dtype=bool)
    blocked[pair[hit]] = True
    return Sightings(sightings.frame[~blocked], sightings.point[~blocked])


def keep_covisible(
    sightings: Sightings,
    points: FloatArray,
    observers: FloatArray,
    frames: Frames,
    params: VisibilityParams,
) -> Sightings:
    """Keep pairs whose line of sight runs along one that a past detection proved clear.

    ``observers`` (P, K, 3) holds, per point, up to K camera centres b that detected it,
    padded with NaN. A pair (camera c, point o) is kept when c lies within
    ``sight_radius`` of a segment o→b: the new line of sight then stays inside a thin
    tube around a clear one, so it cannot cross a wall that the old one did not.
    """
    if not params.use_covisibility or len(sightings.frame) == 0:
        return sightings
    # in chunks of pairs: the (pairs, K, 3) temporaries of a long session's thousands of
    # frames were the map update's peak memory (125 MB for 3 309 frames)
    keep = np.concatenate([
        _covisible(sightings.frame[i:i + _PAIR_CHUNK], sightings.point[i:i + _PAIR_CHUNK],
                   points, observers, frames, params)
        for i in range(0, len(sightings.frame), _PAIR_CHUNK)])
    return Sightings(sightings.frame[keep], sightings.point[keep])


def _covisible(frame: IntArray, point: IntArray, points: FloatArray, observers: FloatArray,
               frames: Frames, params: VisibilityParams) -> BoolArray:
    """``keep_covisible``'s test for the pairs (``frame``, ``point``)."""
    cams = frames.positions[frame][:, None, :]
    target = points[point][:, None, :]
    seen_from = observers[point]
    valid = ~np.isnan(seen_from[..., 0])
    ray = seen_from - target
    length2 = np.sum(ray * ray, axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        along = np.clip(np.sum((cams - target) * ray, axis=2) / length2, 0.0, 1.0)
    closest = target + np.nan_to_num(along)[..., None] * ray
    off_ray = np.linalg.norm(cams - closest, axis=2)
    keep: BoolArray = np.any(valid & (off_ray <= params.sight_radius), axis=1)
    return keep


def observe(
    points: FloatArray,
    point_owner: IntArray,
    observers: FloatArray,
    frames: Frames,
    cameras: tuple[Camera, ...],
    occluders: Occluders,
    params: VisibilityParams,
) -> Sightings:
    """All frame-point pairs in which the session observed the point's place."""
    sightings = frustum_pairs(points, frames, cameras)
    sightings = keep_covisible(sightings, points, observers, frames, params)
    return remove_occluded(
        sightings, points, point_owner, frames, occluders, params.occluder_margin
    )
