"""Which map object a lifted detection shows: its 2D box against the map's boxes projected
into its frame.

A box lifted from depth strays with the depth it was lifted from (a bowl at the image's
edge lifted 0.43 m towards the camera onto something in front of it, the chairs of a
dining table lifted 0.3-0.7 m off), but the detector's 2D box is where the object is in
the image. Projected into the detection's frame (``project``), the box of the map object
that the detection shows covers about the same pixels; a neighbour of its kind half a
metre away does not. So in a session of lifted boxes the map update asks, of each
detection, which map object of its label explains its 2D box best (``shown_objects``),
and lets weak evidence confirm, and a detection sight, only what the images show
(``map_update``; a session object's share of its detections that show an object,
``shown_share``, and the object they show most, ``most_shown``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.geometry import ball_pairs, box_corners, row_iou
from app.domain.observations import Camera, Detections, Frames, Glimpses

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# corners nearer than this (metres along the optical axis) are put at it
_NEAREST = 0.05
NO_IMAGE = -2
"""``shown_objects`` of a detection without a 2D box."""
# (detection, object) pairs projected at once: about 800 bytes of temporaries each
_BLOCK = 8192


def project(center: FloatArray, size: FloatArray, yaw: FloatArray, camera2map: FloatArray,
            intrinsics: FloatArray, image: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Image boxes ``[u_min, v_min, u_max, v_max]`` (K, 4) of K map-frame boxes, each in
    its own view: ``camera2map`` (K, 4, 4), ``intrinsics`` (K, 4) as fx, fy, cx, cy,
    ``image`` (K, 2) width and height. The bounds of the 8 corners' projections, clipped
    to the image as a detector's boxes are; and whether the box's centre is in front of
    the camera (K,)."""
    world = box_corners(center, size, yaw)
    rotation, origin = camera2map[:, :3, :3], camera2map[:, :3, 3]
    rel = np.einsum("kcj,kji->kci", world - origin[:, None, :], rotation)
    ahead = np.einsum("kj,kj->k", center - origin, rotation[:, :, 2]) > _NEAREST
    z = np.maximum(rel[..., 2], _NEAREST)
    u = intrinsics[:, 0, None] * rel[..., 0] / z + intrinsics[:, 2, None]
    v = intrinsics[:, 1, None] * rel[..., 1] / z + intrinsics[:, 3, None]
    width, height = image[:, 0, None], image[:, 1, None]
    boxes = np.stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)], axis=1)
    boxes = np.clip(boxes, 0.0, np.concatenate([width, height, width, height], axis=1))
    return np.asarray(boxes, np.float64), np.asarray(ahead, bool)


def shown_objects(det: Detections, frames: Frames, cameras: tuple[Camera, ...],
                  label: NDArray[np.str_], center: FloatArray, size: FloatArray,
                  yaw: FloatArray, candidate: BoolArray, reach: float,
                  min_iou: float) -> IntArray:
    """(N,) for each detection, the map object (a row of ``label`` / ``center`` / ``size``
    / ``yaw``, among the ``candidate`` rows) of its label whose box comes within ``reach``
    metres of its lifted centre (the centres within ``reach`` plus half the box's
    diagonal: a 3 m couch seen by its end) and, projected into the detection's frame,
    overlaps its 2D box most, with an intersection over union of at least ``min_iou``;
    -1 where none, ``NO_IMAGE`` for a detection without a 2D box (``Detections.bbox``
    None or NaN: the image says nothing, the 3D rules decide)."""
    has_image = np.zeros(len(det), bool) if det.bbox is None else np.isfinite(det.bbox[:, 0])
    shown = np.where(has_image, -1, NO_IMAGE).astype(np.int64)
    rows = np.flatnonzero(candidate)
    if det.bbox is None or not len(det) or not rows.size:
        return shown
    half = 0.5 * np.linalg.norm(size[rows], axis=1)
    d, j = ball_pairs(cKDTree(center[rows]), det.center, reach + float(half.max()))
    m = rows[j]
    near = np.linalg.norm(det.center[d] - center[m], axis=1) <= reach + half[j]
    keep = near & (det.label[d] == label[m]) & has_image[d]
    best = _best_overlap(det.bbox, det.frame, d[keep], m[keep], center, size, yaw, frames,
                         cameras, min_iou, len(det))
    return np.where(has_image, best, NO_IMAGE).astype(np.int64)


def glimpsed(glimpses: Glimpses, frames: Frames, cameras: tuple[Camera, ...],
             view_frame: IntArray, view_row: IntArray, label: NDArray[np.str_],
             center: FloatArray, size: FloatArray, yaw: FloatArray,
             min_iou: float) -> IntArray:
    """(G,) for each glimpse (a 2D box that gave no 3D box), the row of ``label`` /
    ``center`` / ``size`` / ``yaw`` of its label, in view in its frame (the pairs
    ``view_frame`` / ``view_row``, from the visibility model), whose box projected into
    that frame overlaps its 2D box most, with an intersection over union of at least
    ``min_iou``; -1 where none. Without a 3D box of its own, a glimpse is placed by the
    view alone: what the frame had in view of its label, and where in the image."""
    out = np.full(len(glimpses), -1, np.int64)
    if not len(glimpses) or not view_frame.size:
        return out
    # the (glimpse, row) pairs of one frame and one label: a join on frame and label code
    names, codes = np.unique(np.concatenate([glimpses.label, label[view_row]]),
                             return_inverse=True)
    g_key = glimpses.frame * names.size + codes[: len(glimpses)]
    v_key = view_frame * names.size + codes[len(glimpses):]
    by_key = np.argsort(v_key, kind="stable")
    v_key = v_key[by_key]
    lo = np.searchsorted(v_key, g_key, side="left")
    counts = np.searchsorted(v_key, g_key, side="right") - lo
    # a block of glimpses at a time, so that the pairs stay a few MB however many
    ends = np.cumsum(counts)
    start = 0
    while start < len(glimpses):
        stop = max(int(np.searchsorted(ends, ends[start] - counts[start] + _BLOCK * 8,
                                       side="right")), start + 1)
        g, at = _ranges(lo[start:stop], counts[start:stop])
        g += start
        m = view_row[by_key[at]]
        best = _best_overlap(glimpses.bbox, glimpses.frame, g, m, center, size, yaw, frames,
                             cameras, min_iou, len(glimpses))
        out[start:stop] = best[start:stop]
        start = stop
    return out


def another_labels(glimpses: Glimpses, det: Detections, min_iou: float = 0.7) -> BoolArray:
    """(G,) the glimpses that are another label's box: in their frame a detection or
    glimpse of another label, at least as confident, covers the same pixels (IoU of at
    least ``min_iou``). A detector that confuses two classes (a chair also called a
    couch) reports the weaker name on the stronger one's box frame after frame; such a
    glimpse is no evidence of an object of its own label."""
    out = np.zeros(len(glimpses), bool)
    if not len(glimpses):
        return out
    pictured = np.zeros(len(det), bool) if det.bbox is None else np.isfinite(det.bbox[:, 0])
    rows = np.flatnonzero(pictured)
    frame = np.concatenate([det.frame[rows], glimpses.frame])
    names = np.concatenate([det.label[rows], glimpses.label])
    conf = np.concatenate([det.confidence[rows], glimpses.confidence])
    boxes = np.concatenate([np.zeros((0, 4)) if det.bbox is None else det.bbox[rows],
                            glimpses.bbox])
    order = np.argsort(frame, kind="stable")
    lo = np.searchsorted(frame[order], glimpses.frame, side="left")
    counts = np.searchsorted(frame[order], glimpses.frame, side="right") - lo
    g, at = _ranges(lo, counts)
    o = order[at]
    rival = (names[o] != glimpses.label[g]) & (conf[o] >= glimpses.confidence[g])
    g, o = g[rival], o[rival]
    out[g[row_iou(glimpses.bbox[g], boxes[o]) >= min_iou]] = True
    return out


def _ranges(lo: IntArray, counts: IntArray) -> tuple[IntArray, IntArray]:
    """The ranges ``[lo[i], lo[i] + counts[i])`` laid end to end: for each element, the
    range ``i`` it belongs to and its index (the pairs of a join on a sorted key)."""
    owner = np.repeat(np.arange(lo.size, dtype=np.int64), counts)
    start = np.repeat(lo - np.cumsum(counts) + counts, counts)
    return owner, (start + np.arange(owner.size)).astype(np.int64)


def _best_overlap(bbox: FloatArray, frame_of: IntArray, d: IntArray, m: IntArray,
                  center: FloatArray, size: FloatArray, yaw: FloatArray, frames: Frames,
                  cameras: tuple[Camera, ...], min_iou: float, n: int) -> IntArray:
    """(n,) per 2D box (rows of ``bbox`` / ``frame_of``), the candidate ``m`` of the pairs
    ``(d, m)`` whose projected box overlaps it most, at IoU >= ``min_iou``; -1 where none."""
    shown = np.full(n, -1, np.int64)
    if not d.size:
        return shown
    iou = _overlaps(bbox, frame_of, d, center, size, yaw, m, frames, cameras)
    good = iou >= min_iou
    d, m, iou = d[good], m[good], iou[good]
    # per box, the pair of the largest overlap: the last of each run sorted by it
    order = np.lexsort((iou, d))
    d, m = d[order], m[order]
    last = np.concatenate([d[1:] != d[:-1], [True]]) if d.size else np.zeros(0, bool)
    shown[d[last]] = m[last]
    return shown


def own_fit(det: Detections, frames: Frames, cameras: tuple[Camera, ...]) -> FloatArray:
    """(N,) how well each lifted box's own image fits the 2D box it was lifted from
    (intersection over union; NaN without a 2D box). A box that measured its object
    projects onto about the detector's box (0.7-1.0 on the rendered homes), even when
    the border cut it; one lifted onto something else, behind a wall or across two
    objects, does not (0.2-0.3 for a chair lifted below the floor)."""
    if det.bbox is None:
        return np.full(len(det), np.nan)
    has_image = np.isfinite(det.bbox[:, 0])
    rows = np.arange(len(det))
    fit = _overlaps(det.bbox, det.frame, rows, det.center, det.size, det.yaw, rows, frames,
                    cameras)
    return np.where(has_image, fit, np.nan)


def best_fits(det: Detections, frames: Frames, cameras: tuple[Camera, ...],
              detection_track: IntArray, t: IntArray, centers: FloatArray, size: FloatArray,
              yaw: FloatArray) -> IntArray:
    """(K,) for each session object ``t[k]`` (distinct tracks of ``detection_track``),
    the index of the candidate centre ``centers[k]`` (K, C, 3) at which a box of extents
    ``size[k]`` and yaw ``yaw[k]`` images best onto the 2D boxes of its detections (the
    largest sum of their IoUs: every candidate is scored on the same boxes, so the
    largest mean); the first of the best. 0 for one without 2D boxes."""
    k_count, c_count = centers.shape[0], centers.shape[1]
    out = np.zeros(k_count, np.int64)
    if det.bbox is None or not k_count:
        return out
    slot = np.full(int(detection_track.max(initial=-1)) + 1, -1, np.int64)
    slot[t] = np.arange(k_count)
    tracked = detection_track >= 0
    rows = np.flatnonzero(tracked & np.isfinite(det.bbox[:, 0]))
    rows = rows[slot[detection_track[rows]] >= 0]
    if not rows.size:
        return out
    k = slot[detection_track[rows]]
    d = np.repeat(rows, c_count)
    m = (np.repeat(k, c_count) * c_count + np.tile(np.arange(c_count), rows.size))
    iou = _overlaps(det.bbox, det.frame, d, centers.reshape(-1, 3),
                    np.repeat(size, c_count, axis=0), np.repeat(yaw, c_count), m, frames,
                    cameras)
    total = np.bincount(m, weights=iou, minlength=k_count * c_count).reshape(k_count, -1)
    out[:] = np.argmax(total, axis=1)
    return out


def _overlaps(bbox: FloatArray, frame_of: IntArray, d: IntArray, center: FloatArray,
              size: FloatArray, yaw: FloatArray, m: IntArray, frames: Frames,
              cameras: tuple[Camera, ...]) -> FloatArray:
    """(K,) for the pairs ``(d, m)``, the IoU of 2D box ``bbox[d]`` (of frame
    ``frame_of[d]``) with the image of box ``m`` (``center`` / ``size`` / ``yaw``) in that
    frame; 0 for a box whose centre is behind the camera."""
    intrinsics = np.array([[c.fx, c.fy, c.cx, c.cy] for c in cameras], np.float64)
    image = np.array([[c.width, c.height] for c in cameras], np.float64)
    iou = np.zeros(d.size)
    for start in range(0, d.size, _BLOCK):  # a few MB at a time, however many pairs
        k = slice(start, start + _BLOCK)
        frame = frame_of[d[k]]
        cams = frames.camera[frame]
        boxes, ahead = project(center[m[k]], size[m[k]], yaw[m[k]],
                               frames.camera2map[frame], intrinsics[cams], image[cams])
        iou[k] = np.where(ahead, row_iou(bbox[d[k]], boxes), 0.0)
    return iou


def _shown_counts(detection_track: IntArray, shows: IntArray, n_tracks: int, width: int
                  ) -> tuple[IntArray, IntArray, IntArray]:
    """The (session object, map object) keys ``track * width + object`` that detections
    show (sorted), how many detections show each, and per session object how many of its
    detections have a 2D box: 0 when fewer than half of them have one (a session object
    of mostly uploaded 3D boxes without 2D boxes, in a session of mostly lifted ones: a
    single 2D box does not speak for all)."""
    tracked = detection_track >= 0
    pictured = tracked & (shows != NO_IMAGE)
    with_image = np.bincount(detection_track[pictured], minlength=n_tracks)
    total = np.bincount(detection_track[tracked], minlength=n_tracks)
    with_image[2 * with_image < total] = 0
    showing = tracked & (shows >= 0)
    keys, counts = np.unique(detection_track[showing] * width + shows[showing],
                             return_counts=True)
    return keys, counts, with_image


def shown_share(detection_track: IntArray, shows: IntArray, n_tracks: int, n_map: int,
                ti: IntArray, mi: IntArray) -> FloatArray:
    """(len(ti),): the share of session object ``ti[k]``'s detections with a 2D box whose
    box shows map object ``mi[k]`` (``shown_objects``; ``detection_track`` (N,) the session
    object of each detection, -1 for none); 1 for a session object with 2D boxes for
    fewer than half of its detections (the image says nothing against it)."""
    width = max(n_map, 1)
    keys, counts, with_image = _shown_counts(detection_track, shows, n_tracks, width)
    pair = ti * width + mi
    at = np.minimum(np.searchsorted(keys, pair), max(keys.size - 1, 0))
    shown = np.where(keys[at] == pair, counts[at], 0) if keys.size else np.zeros(ti.size)
    share = np.where(with_image[ti] > 0, shown / np.maximum(with_image[ti], 1), 1.0)
    return np.asarray(share, np.float64)


def most_shown(detection_track: IntArray, shows: IntArray, n_tracks: int, n_map: int
               ) -> tuple[IntArray, FloatArray]:
    """Per session object (T,): the map object its detections' 2D boxes show most often
    (``shown_objects``; -1 for none) and the share of its detections with a 2D box that
    show it (0 when fewer than half of its detections have one)."""
    width = max(n_map, 1)
    keys, counts, with_image = _shown_counts(detection_track, shows, n_tracks, width)
    shown = np.full(n_tracks, -1, np.int64)
    share = np.zeros(n_tracks)
    if keys.size:
        order = np.lexsort((counts, keys // width))
        keys, counts = keys[order], counts[order]
        track = keys // width
        last = np.concatenate([track[1:] != track[:-1], [True]])
        shown[track[last]] = keys[last] % width
        share[track[last]] = counts[last] / np.maximum(with_image[track[last]], 1)
    shown[with_image == 0], share[with_image == 0] = -1, 0.0
    return shown, share
