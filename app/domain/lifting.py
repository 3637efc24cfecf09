"""Lift the 2D detections of an RGB-D frame to 3D boxes in the map frame (DESIGN.md step 3).

Seed 003, section III ("cuboid representation"), from a 2D box and the depth image:

* only detections with confidence ``p(o|I) > 0.7`` are kept;
* minimum object depth: the median of the 2 % smallest valid depths inside the 2D box;
* maximum object depth: a flood fill from the minimum-depth pixel that joins neighbouring
  pixels whose depths differ by less than θ (0.15 m); the largest depth it reaches;
* mean depth = (min + max) / 2; the centroid is the 2D box centre back-projected at the
  mean depth, the extent the 2D box's width and height at that depth and max − min along
  the optical axis.

The flood fill is a connected-components labelling of the graph whose nodes are the valid
pixels of the box and whose edges join 4-neighbours with depths closer than θ
(``flood_labels``, one ``scipy.ndimage.label`` call per box, no loop over pixels); the
component of the seed pixel is the paper's flood-filled region.

The paper's box is aligned with the camera, and its depth extent is whatever the flood
fill reached: on a table it runs over the table top, so ``max − min`` measures the table,
not the cup. The flood-filled pixels, back-projected, are a point set of the object's
visible surface, and a better box is cheap to get from them (``method="oriented"``, the
default):

* a support surface under the object (a table top or the floor that the fill ran onto)
  is removed, and its height is the bottom of the box: the highest horizontal surface
  at or below the object region's lowest points (``_surface_below``; horizontal: its
  points run on away from the camera, where the lower edge of an upright face, a table
  top's front edge or a bottle cut by its 2D box's bottom, keeps one distance);
* the top is a high percentile of the remaining points' heights;
* the footprint is the minimum-area rectangle of the points' (x, y), with trimmed
  (percentile) extents against stray pixels, searched over yaw in [0, π/2), of the
  points above the lowest quarter of the object's height (``_standing_part``: what lies
  flat beside it, a book behind a bottle, is no part of it);
* the box is gravity-aligned (z up in the map frame), as the contract's ``box3d`` is.

The paper's seed can lie on an occluder (the top of a box in front covers the bottom
edge of the 2D box): the support is looked for under the nearest flood-filled region
that covers a fair share of the 2D box instead (``_object_region``). When too few points
remain, the paper's box is returned (status ``PAPER``). Both boxes are always returned,
so the caller (or a test) can compare them; ``tests/domain/test_lifting.py`` measures
both against depth rendered from known geometry.

Neighbours (chairs pushed together at a table, a chair at the table, things side by
side on furniture) touch in depth, so seed 003's flood fill joins them, and inside the
2D box nothing says where the object ends. The box is the detector's box of the whole
object, though, so the object ends where the box ends: the flood fill is looked at
beyond the box too (``_window``: the box grown by a slack of 0.1 m at the object's
depth, then by ``spill_margin`` of its size); without the support it splits into pieces
(one flood fill of the window), and the object's piece is the one that fills the box
most and runs on beyond its slack least (``_piece``), unless it runs on beyond the box
in front of a piece that ends within it (the front chair that hides most of the one
behind); its pixels in the box are the points of the oriented box. When even that piece
runs on beyond the box, what the box shows is joined to something else (the neighbour
chair, the table top, the wall behind): the row is not ``contained``, so ``partial``. A
partial row of a label with a size prior gets the class's typical box behind a near
surface (``prior_box``); of the near surfaces of the pieces in the box, the one at which
that box's image matches the 2D box best (``_prior_near``: a chair placed at the near
surface of the chair in front of it is too large in the image, at the wall behind too
small), and it places an object only when the match (intersection over union,
``prior_fit``) reaches ``PRIOR_FIT``.

The 2D box also bounds the box that the depth gives, where the depth shows less than
the object (issue 3, every session of the rendered home as 2D boxes and depth):

* its top and bottom: a chair's back that the sensor misses, the bottom of a chair
  hidden by the one in front, are inside the detector's box; a box standing on a
  support reaches up (and, when something stands in front, down) as far as the 2D box
  does (``_fit_to_image``);
* its depth along the line of sight: a face seen head-on (a bottle on a counter at the
  camera's height) gives a box as thin as the sensor's noise, made as deep as the class
  is for its width, behind the face (``_complete_depth``); and seen from above, a box
  whose far top edge reaches higher in the image than the 2D box is too deep, cut back
  to no less than its width (``_trim_depth_to_image``).

Only gaps of more than a quarter of the 2D box's height count (a real detector's box is
loose by a few pixels: the 7-Scenes kitchen's cups would grow by 2 cm), and an edge of
the 2D box near the image border says nothing.

Rendered home sessions (``tests/test_rendered_bundles.py``: the demo's session 5 as 2D
boxes and depth) went from change F1 0.895 and 0.923 to 1.000 and 0.938 (box3d: 1.000)
when the lifting began to look beyond each box, and sim-public public-a's L2 bundle
stays at its box3d score (0.951).

Known limit: an object without depth readings of its own (dark, glossy, or nearer than
the sensor's minimum range) leaves only the surface behind or under it in its 2D box;
both estimates then measure that surface (in the real 7-Scenes kitchen, a cup seen from
above at 0.8 m gives a flat box on the table about 0.1 m from the cup). With a typical
size for its class, such a flat box is implausible (``size_plausible``), so partial: it
confirms the cup, it places none.

API: ``lift_frame`` lifts one frame's detections, ``lift_frames`` those of many frames
(rows in input order), ``to_detections`` turns the lifted rows into the map-frame
``observations.Detections`` that tracking takes.

Frames: ``camera2map`` (4, 4) maps points from the camera's optical frame (x right,
y down, z forward, metres) to the map frame (z up). Pixels: ``(u, v)`` with ``u`` the
column and ``v`` the row; pixel (u, v) is centred on those coordinates, the convention of
the intrinsics ``cx = 319.5`` for a 640-pixel-wide image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from app.domain.geometry import box_corners, box_iou
from app.domain.observations import Camera, Detections

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
DepthImage = NDArray[Any]  # (H, W) integer (scaled by depth_scale) or float metres

# status of a lifted detection
ORIENTED = 0  # the oriented box of the flood-filled points
PAPER = 1  # seed 003's box (asked for, or too few points for the oriented box)
LOW_CONFIDENCE = 2  # confidence at or below the threshold: not lifted
NO_DEPTH = 3  # no valid depth reading inside the 2D box: not liftable
PRIOR = 4  # a partial view: the class's typical box behind the visible surface
STATUS_NAMES = ("oriented", "paper", "low_confidence", "no_depth", "prior")
# a prior box places an object only where its image covers the 2D box this well
# (intersection over union); below, it only confirms one (``LiftedBoxes.usable``)
PRIOR_FIT = 0.6


# Typical sizes of common indoor COCO classes (metres: the longer and the shorter side of
# the footprint, the height), from ordinary furniture and household dimensions. A lifted
# box far from its class's size did not measure the object: the flood fill ran onto a
# neighbour (a chair joined to the table it stands at), or it saw only a sliver of it
# (the rest hidden or outside the image), or a surface behind it. Such a box is marked
# ``partial`` (``LiftedBoxes``): its centre can be off by a metre.
SIZE_PRIORS: dict[str, tuple[float, float, float]] = {
    "chair": (0.5, 0.5, 0.9),
    "couch": (2.0, 0.9, 0.85),
    "bed": (2.0, 1.5, 0.5),
    "dining table": (1.2, 0.8, 0.75),
    "refrigerator": (0.75, 0.7, 1.8),
    "tv": (1.2, 0.08, 0.7),
    "potted plant": (0.4, 0.4, 0.9),
    "toilet": (0.7, 0.4, 0.75),
    "sink": (0.6, 0.45, 0.2),
    "oven": (0.6, 0.6, 0.85),
    "microwave": (0.5, 0.35, 0.3),
    "laptop": (0.33, 0.23, 0.02),
    "keyboard": (0.44, 0.14, 0.03),
    "book": (0.22, 0.15, 0.03),
    "remote": (0.18, 0.05, 0.02),
    "cell phone": (0.15, 0.07, 0.01),
    "backpack": (0.32, 0.2, 0.45),
    "handbag": (0.3, 0.12, 0.25),
    "suitcase": (0.65, 0.42, 0.25),
    "cup": (0.08, 0.08, 0.1),
    "bottle": (0.07, 0.07, 0.25),
    "bowl": (0.15, 0.15, 0.07),
}


class LiftingError(ValueError):
    """Inputs that cannot be lifted: wrong shapes, a bad depth scale or pose."""


@dataclass(frozen=True)
class LiftParams:
    """Tunables of the lifting; the defaults of seed 003 section III where it gives one.

    ``min_confidence`` is the paper's 0.7 (kept: ``confidence > min_confidence``);
    ``theta`` (metres) its flood-fill threshold; ``near_fraction`` its 2 %. The flood fill
    runs on the box subsampled to at most ``max_side`` pixels per side (a larger box is
    read every k-th pixel: the statistics need a few thousand samples, not 100 000).
    The oriented box is fitted to the nearest flood-filled region that covers at least
    ``min_region_fraction`` of the box (``_object_region``) and needs ``min_points``
    samples of it; ``trim`` is the percentage
    of points ignored at each end of every extent; a support surface is a share of at
    least ``support_fraction`` of the points within ``support_tolerance`` metres above the
    lowest ones (the ``trim``-th percentile of their heights). ``yaw_step`` (radians) is
    the resolution of the footprint's yaw search, refined once to a fifth of it, on
    ``max_fit_points`` points spread over the set; the extents are trimmed percentiles
    of ``max_extent_points`` of them. ``border_margin`` (pixels) is how near the image
    border a box is truncated; ``max_occluded`` the hidden share beyond which a box is
    partial, as it is outside ``footprint_ratio`` and ``height_ratio`` of its class's
    size (sizes floored at ``size_floor`` metres); ``prior_boxes`` gives partial rows
    their class's typical box. Beyond the box (``_window``, ``_piece``): a slack of
    ``box_slack`` metres at the object's depth, then ``spill_margin`` of the box's size,
    read on a grid of at most ``max_window`` samples per side; a piece with more than
    ``max_spill`` of its pixels beyond the slack is not contained; one with at most
    ``own_spill`` ends within the box, and is the object's behind a piece in front that
    does not, when it has ``behind_share`` of that one's pixels in the box. A support is
    horizontal when its points' distances from the camera spread over ``support_depth``
    metres (``_surface_below``); the footprint is fitted to the points above
    ``low_share`` of the object's height. The 2D box bounds the box (``_fit_to_image``):
    beyond ``image_slack`` of its height (and ``image_slack_px`` pixels), and not within
    ``image_border`` of the image's height from its border, the top or the bottom moves
    by at most ``image_reach`` metres, the bottom only where more than ``hidden_bottom``
    of the box is hidden by something in front; a footprint side along the line of sight
    shorter than ``thin_ratio`` of the side across it is a face seen head-on, completed
    where the camera is not ``top_view`` metres above the box's top
    (``_complete_depth``), and seen from above, a footprint longer along the line of
    sight than across it is cut back to the 2D box's top (``_trim_depth_to_image``).
    """

    min_confidence: float = 0.7
    theta: float = 0.15
    near_fraction: float = 0.02
    max_side: int = 96
    method: Literal["oriented", "paper"] = "oriented"
    min_points: int = 20
    min_region_fraction: float = 0.2
    trim: float = 1.0
    support_tolerance: float = 0.025
    support_fraction: float = 0.03
    support_depth: float = 0.05
    low_share: float = 0.25
    thin_ratio: float = 0.5
    top_view: float = 0.1
    yaw_step: float = float(np.deg2rad(5.0))
    max_fit_points: int = 128
    max_extent_points: int = 1024
    border_margin: float = 1.0
    max_occluded: float = 0.5
    footprint_ratio: float = 2.0
    height_ratio: float = 2.5
    size_floor: float = 0.1
    prior_boxes: bool = True
    spill_margin: float = 0.15
    max_window: int = 160
    max_spill: float = 0.25
    own_spill: float = 0.05
    behind_share: float = 0.3
    hidden_bottom: float = 0.1
    image_slack: float = 0.25
    image_slack_px: float = 2.0
    image_reach: float = 1.5
    image_border: float = 0.02
    box_slack: float = 0.1


@dataclass(frozen=True)
class LiftedBoxes:
    """3D boxes of a frame's detections in the map frame, one row per input detection.

    ``center`` and ``size`` (N, 3) metres, ``yaw`` (N,) radians about map z: the chosen
    estimate (``status`` ``ORIENTED`` or ``PAPER``), NaN where the detection was not
    lifted (``LOW_CONFIDENCE``, ``NO_DEPTH``). ``paper_center``, ``paper_size`` and
    ``paper_yaw`` hold seed 003's box for every lifted row. ``n_points`` (N,) counts the
    flood-filled (subsampled) pixels; ``depth_min`` and ``depth_max`` (N,) are the
    paper's minimum and maximum object depths along the optical axis, metres.

    Quality of the extent, (N,): ``truncated``, the 2D box reaches the image border;
    ``occluded``, the share of the box's valid pixels clearly nearer than the object
    (something in front of it); ``partial``, the box is not a measurement of the whole
    object (mostly occluded, joined to something beyond the 2D box, or its size is
    implausible for its label, see ``LiftParams``): the object was seen there, but its
    centre and size are not to be trusted; ``contained``, the object's depth piece ends
    within the 2D box (True where not measured); ``prior_fit``, for a ``PRIOR`` box, the
    intersection over union of its image with the 2D box (NaN otherwise).
    """

    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    status: NDArray[np.int8]
    n_points: IntArray
    depth_min: FloatArray
    depth_max: FloatArray
    paper_center: FloatArray
    paper_size: FloatArray
    paper_yaw: FloatArray
    truncated: BoolArray
    occluded: FloatArray
    partial: BoolArray
    contained: BoolArray
    prior_fit: FloatArray

    def __len__(self) -> int:
        return int(self.status.shape[0])

    @property
    def lifted(self) -> BoolArray:
        """Rows that carry a box (``ORIENTED``, ``PAPER`` or ``PRIOR``), (N,)."""
        out: BoolArray = (self.status <= PAPER) | (self.status == PRIOR)
        return out

    @property
    def usable(self) -> BoolArray:
        """Rows whose box may place an object, (N,): lifted, not cut by the image border,
        and not a partial view, unless its prior box matches the 2D box (``PRIOR_FIT``).

        A box cut by the border measures the visible part: its centre is off towards
        the image (on sim-public public-a's L2 bundle, a refrigerator cut at the top
        lifted 0.3 m low and aside, a table seen from its corner 0.6 m off). Such a row
        may confirm an object seen whole before, not place one (the worker stores it as
        ``partial``, ``tracking`` and ``map_update``)."""
        with np.errstate(invalid="ignore"):
            fits = (self.status == PRIOR) & (self.prior_fit >= PRIOR_FIT)
        out: BoolArray = self.lifted & ~self.truncated & (~self.partial | fits)
        return out

    @classmethod
    def empty(cls, n: int = 0) -> LiftedBoxes:
        """``n`` rows of nothing (status ``NO_DEPTH``)."""
        nan3 = np.full((n, 3), np.nan)
        return cls(
            center=nan3.copy(), size=nan3.copy(), yaw=np.full(n, np.nan),
            status=np.full(n, NO_DEPTH, np.int8), n_points=np.zeros(n, np.int64),
            depth_min=np.full(n, np.nan), depth_max=np.full(n, np.nan),
            paper_center=nan3.copy(), paper_size=nan3.copy(), paper_yaw=np.full(n, np.nan),
            truncated=np.zeros(n, bool), occluded=np.full(n, np.nan),
            partial=np.zeros(n, bool), contained=np.ones(n, bool),
            prior_fit=np.full(n, np.nan),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[LiftedBoxes]) -> LiftedBoxes:
        """Rows of ``parts`` one after the other."""
        if not parts:
            return cls.empty()
        return cls(**{
            name: np.concatenate([getattr(p, name) for p in parts])
            for name in cls.__dataclass_fields__
        })

    def take(self, rows: IntArray) -> LiftedBoxes:
        """The rows ``rows``, in that order."""
        return LiftedBoxes(**{
            name: getattr(self, name)[rows] for name in self.__dataclass_fields__
        })


ROTATION_TOLERANCE = 1e-3


def check_camera2map(camera2map: FloatArray) -> FloatArray:
    """``camera2map`` as a float64 (4, 4) rigid transform, or ``LiftingError``.

    A rotation block off orthonormal by at most ``ROTATION_TOLERANCE`` (poses written
    with few digits, such as 7-Scenes', are off by 4e-4) is replaced by the nearest
    rotation (polar decomposition), so that lifted points are moved rigidly.
    """
    m = np.array(camera2map, dtype=np.float64)
    if m.shape != (4, 4):
        raise LiftingError(f"camera2map must have shape (4, 4), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise LiftingError("camera2map has non-finite entries")
    r = m[:3, :3]
    off = float(np.abs(r.T @ r - np.eye(3)).max())
    if off > ROTATION_TOLERANCE or np.linalg.det(r) < 0:
        raise LiftingError(
            f"camera2map's rotation is not a rotation matrix (R^T R - I is off by {off:.2g})"
        )
    if off > 1e-9:
        u, _, vt = np.linalg.svd(r)
        m[:3, :3] = u @ vt
    return m


def depth_in_metres(depth: DepthImage, depth_scale: float) -> NDArray[np.float32]:
    """A depth image in metres, (H, W) float32, 0 where there is no reading.

    ``depth`` is either integer (the contract's 16-bit PNG: metres = value / depth_scale)
    or float (already metres; NaN, infinities and negative values become 0).
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise LiftingError(f"a depth image must have shape (H, W), got {d.shape}")
    if np.issubdtype(d.dtype, np.integer):
        if not np.isfinite(depth_scale) or depth_scale <= 0:
            raise LiftingError(f"depth_scale must be a positive number, got {depth_scale}")
        return (d.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
    if not np.issubdtype(d.dtype, np.floating):
        raise LiftingError(f"a depth image must be integer or float, got {d.dtype}")
    out = d.astype(np.float32)
    out[~np.isfinite(out) | (out < 0)] = 0.0
    return out


@dataclass(frozen=True)
class _Crop:
    """One 2D box's subsampled depth: ``z`` (h, w) metres (0 = none), pixel origin, step."""

    z: NDArray[np.float32]
    valid: BoolArray
    u0: int
    v0: int
    step: int
    bbox: FloatArray  # the 2D box clipped to the image, [u_min, v_min, u_max, v_max]


def _depths(raw: DepthImage, metres: bool, scale: float, camera: Camera
            ) -> tuple[NDArray[np.float32], BoolArray]:
    """A depth crop in metres and its valid readings (within the camera's range)."""
    z = raw.astype(np.float32) if metres else raw.astype(np.float32) / np.float32(scale)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0) & (z >= camera.min_range) & (z <= camera.max_range)
    return z, valid


def _crop(
    depth: DepthImage, metres: bool, scale: float, bbox: FloatArray, camera: Camera,
    params: LiftParams,
) -> _Crop | None:
    height, width = depth.shape
    u_min, v_min = max(float(bbox[0]), 0.0), max(float(bbox[1]), 0.0)
    u_max, v_max = min(float(bbox[2]), float(width)), min(float(bbox[3]), float(height))
    u0, v0 = int(np.floor(u_min)), int(np.floor(v_min))
    u1, v1 = int(np.ceil(u_max)), int(np.ceil(v_max))
    if u1 <= u0 or v1 <= v0:
        return None
    step = max(1, -(-max(u1 - u0, v1 - v0) // params.max_side))
    z, valid = _depths(depth[v0:v1:step, u0:u1:step], metres, scale, camera)
    if not valid.any():
        return None
    return _Crop(z, valid, u0, v0, step, np.array([u_min, v_min, u_max, v_max]))


@dataclass(frozen=True)
class _Window:
    """A 2D box's crop grown by a margin on every side: ``crop`` the grown crop, on the
    box crop's pixel grid read every ``k``-th sample (a grown window of a large box
    needs no more samples than the box); ``top`` and ``left`` the box's first row and
    column in it; of its pixels (h·w,), ``inside`` those in the box and ``beyond`` those
    farther from the box than the slack of ``_window``."""

    crop: _Crop
    k: int
    top: int
    left: int
    inside: BoolArray
    beyond: BoolArray

    def flat(self, inner: IntArray, inner_width: int) -> IntArray:
        """Flat indices into the grown crop of those of the flat indices ``inner`` into
        the box's crop that lie on its grid."""
        i, j = np.divmod(inner, inner_width)
        on = (i % self.k == 0) & (j % self.k == 0)
        out: IntArray = ((i[on] // self.k + self.top) * self.crop.z.shape[1]
                         + j[on] // self.k + self.left)
        return out


def _window(
    depth: DepthImage, metres: bool, scale: float, crop: _Crop, camera: Camera,
    params: LiftParams, near: float,
) -> _Window:
    """``crop`` grown on each side, within the image, by a slack of ``params.box_slack``
    metres at depth ``near`` (a detector's box is off by a few centimetres) and then by
    ``params.spill_margin`` of its size (at least two samples)."""
    height, width = depth.shape
    h, w = crop.z.shape
    slack = params.box_slack * camera.fx / max(near, 1e-3) / crop.step  # box samples
    grow_v = slack + max(2.0, params.spill_margin * h)
    grow_u = slack + max(2.0, params.spill_margin * w)
    k = max(1, -(-int(np.ceil(max(h + 2 * grow_v, w + 2 * grow_u))) // params.max_window))
    step = crop.step * k
    h_k, w_k = -(-h // k), -(-w // k)  # the box's samples on the window's grid
    slack_k, grow_v, grow_u = (int(np.ceil(x / k)) for x in (slack, grow_v, grow_u))
    top = min(grow_v, crop.v0 // step)
    left = min(grow_u, crop.u0 // step)
    bottom = max(0, min(grow_v, (height - 1 - crop.v0 - (h_k - 1) * step) // step))
    right = max(0, min(grow_u, (width - 1 - crop.u0 - (w_k - 1) * step) // step))
    v0, u0 = crop.v0 - top * step, crop.u0 - left * step
    raw = depth[v0:v0 + (top + h_k + bottom) * step:step,
                u0:u0 + (left + w_k + right) * step:step]
    z, valid = _depths(raw, metres, scale, camera)
    inside = np.zeros(z.shape, bool)
    inside[top:top + h_k, left:left + w_k] = True
    beyond = np.ones(z.shape, bool)
    beyond[max(0, top - slack_k):top + h_k + slack_k,
           max(0, left - slack_k):left + w_k + slack_k] = False
    return _Window(_Crop(z, valid, u0, v0, step, crop.bbox), k, top, left, inside.ravel(),
                   beyond.ravel())


_CROSS = ndimage.generate_binary_structure(2, 1)  # 4-connectivity


def flood_labels(
    z: NDArray[np.float32], valid: BoolArray, theta: float
) -> NDArray[np.int32]:
    """Flood-fill regions of a depth crop: connected components of the valid pixels,
    4-neighbours joined where their depths differ by less than ``theta`` (seed 003 III).

    ``z`` (h, w) metres and ``valid`` (h, w) bool. Returns labels (h, w), 0 on invalid
    pixels. The graph is labelled exactly with ``scipy.ndimage.label`` on a grid of twice
    the resolution whose even cells are the pixels and whose odd cells between two pixels
    are the edges: two pixels share a label iff a path of edges joins them.
    """
    h, w = z.shape
    grid = np.zeros((2 * h - 1, 2 * w - 1), bool)
    grid[::2, ::2] = valid
    grid[::2, 1::2] = valid[:, :-1] & valid[:, 1:] & (np.abs(z[:, 1:] - z[:, :-1]) < theta)
    grid[1::2, ::2] = valid[:-1, :] & valid[1:, :] & (np.abs(z[1:, :] - z[:-1, :]) < theta)
    labels = np.empty(grid.shape, np.int32)
    ndimage.label(grid, structure=_CROSS, output=labels)
    out: NDArray[np.int32] = labels[::2, ::2]
    return out


def _seed(crop: _Crop, near_fraction: float) -> tuple[float, int]:
    """Seed 003's minimum object depth and the flat index of the pixel that carries it."""
    flat = crop.z.ravel()
    valid_index = np.flatnonzero(crop.valid.ravel())
    values = flat[valid_index]
    k = max(1, int(np.ceil(near_fraction * values.size)))
    nearest = np.argpartition(values, k - 1)[:k] if k < values.size else np.arange(values.size)
    z_min = _median(values[nearest])
    seed = valid_index[nearest[np.argmin(np.abs(values[nearest] - z_min))]]
    return z_min, int(seed)


def _object_region(
    crop_labels: NDArray[np.int32], crop: _Crop, seed_region: BoolArray, params: LiftParams
) -> BoolArray:
    """The flood-filled region that the oriented box is fitted to, (h·w,) bool.

    The paper's seed, the nearest pixels of the box, belongs to an occluder when another
    object covers an edge of the box (the top of a box in front, a chair back): its
    region is then a sliver. Among the regions that cover at least
    ``params.min_region_fraction`` of the box's valid pixels, the nearest (by median
    depth) is the object: the background behind it is farther, a sliver is too small.
    Without such a region, the paper's.
    """
    valid = crop.valid.ravel()
    counts = np.bincount(crop_labels[valid])
    big = np.flatnonzero(counts >= params.min_region_fraction * valid.sum())
    if big.size <= 1:
        return seed_region if big.size == 0 else crop_labels == big[0]
    flat_z = crop.z.ravel().astype(np.float64)
    depth = [_median(flat_z[crop_labels == label]) for label in big]
    out: BoolArray = crop_labels == big[int(np.argmin(depth))]
    return out


def _touches_border(bbox: FloatArray, shape: tuple[int, ...], margin: float) -> bool:
    """Whether the (clipped) 2D box reaches within ``margin`` pixels of the image edge:
    the object may go on beyond it, so the box shows part of it."""
    height, width = shape[0], shape[1]
    return bool(bbox[0] <= margin or bbox[1] <= margin
                or bbox[2] >= width - margin or bbox[3] >= height - margin)


def _occluded_share(
    crop: _Crop, depths: NDArray[np.floating[Any]], params: LiftParams
) -> tuple[float, float]:
    """The share of the 2D box's valid pixels that lie clearly nearer (by more than θ)
    than the object's pixels ``depths`` (a surface in front of the object hides that part
    of it), and the depth of the object's near surface (their 5th percentile), metres."""
    valid = crop.valid.ravel()
    flat_z = crop.z.ravel()
    if depths.size == 0 or not valid.any():
        return 1.0, float("nan")
    near = float(np.percentile(depths, 5.0))
    return (float(np.count_nonzero(valid & (flat_z < near - params.theta)) / valid.sum()),
            near)


@dataclass(frozen=True)
class _Piece:
    """What the grown window says of a 2D box's object (``_piece``): the object's piece
    inside the box, as map-frame ``points`` (P, 3) and their ``depths`` (P,) along the
    optical axis; ``bottom``, the height of the support under it (NaN for none); whether
    that piece ends within the box (``contained``); and the near surfaces (metres) of
    every piece that fills enough of the box, where a prior box may stand
    (``_prior_near``); ``ground``, the lowest height that the window sees (its
    ``trim``-th percentile), below which no box reaches (``_fit_to_image``)."""

    points: FloatArray
    depths: NDArray[np.float32]
    bottom: float
    contained: bool
    nears: FloatArray
    ground: float


def _window_points(window: _Window, camera: Camera, rotation: FloatArray,
                   translation: FloatArray) -> FloatArray:
    """The map-frame points (h·w, 3) of the grown window's pixels (zero depth where
    there is no reading)."""
    wide = window.crop
    h, w = wide.z.shape
    z = wide.z.astype(np.float64)
    u = (wide.u0 + wide.step * np.arange(w) - camera.cx) / camera.fx
    v = (wide.v0 + wide.step * np.arange(h) - camera.cy) / camera.fy
    rays = np.stack([np.broadcast_to(u[None, :], (h, w)), np.broadcast_to(v[:, None], (h, w)),
                     np.ones((h, w))], axis=2) * z[..., None]
    points: FloatArray = rays.reshape(-1, 3) @ rotation.T + translation
    return points


def _piece(
    window: _Window, region: IntArray, camera: Camera, rotation: FloatArray,
    translation: FloatArray, params: LiftParams,
) -> _Piece:
    """The object's piece of the grown window, and whether it ends where the 2D box
    ends (seed 003 III's flood fill, looked at beyond the box; module docstring).

    ``region`` (flat indices into the window) is the object region of the 2D box. The
    support under it (the highest horizontal surface in the window at or below the
    region's lowest points, ``_surface_below``) and anything lower (a floor beyond a
    table's edge) are taken out of the window, and what is left is flood-filled once:
    the pieces. The detector's box is the box of the whole object, so the object's piece
    ends within it, give or take the window's slack; a piece that runs on beyond it is
    something else that the box cuts: the wall behind, a neighbour chair, the table a
    chair stands at. Each piece with at least ``params.min_points`` pixels in the box
    scores its pixels in the box less its pixels beyond the slack, scaled so that a
    surface filling the window scores about 0; the best is the object's piece, unless it
    runs on beyond the box (more than ``params.own_spill`` of it) in front of a piece
    that ends within it and has ``params.behind_share`` of its pixels in the box (the
    front chair hiding most of the one that the box frames). The piece is *contained*
    when at most ``params.max_spill`` of its pixels lie beyond the slack, and its pixels
    in the box are the points of the object's box. Without a support the object lies
    flat on the surface that it joins (a book on a table, seed 003's region as it is):
    contained. Without a piece, seed 003's region.
    """
    wide = window.crop
    points = _window_points(window, camera, rotation, translation)
    height = points[:, 2]
    valid = wide.valid.ravel()
    reach = np.hypot(points[:, 0] - translation[0], points[:, 1] - translation[1])
    # the highest horizontal surface in the window at or below the region's bottom
    top = float(_trimmed_bounds(height[region], params.trim)[0]) + params.support_tolerance
    level, bottom = _surface_below(height[valid], reach[valid], top, params)
    if level is not None and np.count_nonzero(height[region] > level) < params.min_points:
        level, bottom = None, float("nan")  # a flat object is its own surface
    ground = float(_trimmed_bounds(height[valid], params.trim)[0])
    nodes = valid if level is None else valid & (height > level)
    pieces = flood_labels(wide.z, nodes.reshape(wide.z.shape), params.theta).ravel()
    n_in = np.bincount(pieces[window.inside], minlength=int(pieces.max()) + 1)
    n_beyond = np.bincount(pieces[window.beyond], minlength=n_in.size)
    n_in[0] = 0
    candidates = np.flatnonzero(n_in >= params.min_points)
    flat_z = wide.z.ravel()
    if candidates.size == 0:  # nothing stands out of the support: seed 003's region
        return _Piece(points[region], flat_z[region], float("nan"), True, np.zeros(0), ground)
    ratio = float(np.count_nonzero(window.inside)) / max(int(np.count_nonzero(window.beyond)), 1)
    best = int(np.argmax(n_in[candidates] - ratio * n_beyond[candidates]))
    spills = n_beyond[candidates] / (n_in[candidates] + n_beyond[candidates])
    in_pieces, in_depths = pieces[window.inside], flat_z[window.inside]
    nears = np.array([np.percentile(in_depths[in_pieces == c], 5.0)
                      for c in candidates.tolist()])
    # a piece in front that runs on beyond the box hides the one the box frames: a piece
    # behind it that ends within the box, not much smaller
    behind = ((spills <= params.own_spill) & (nears > nears[best] + params.theta)
              & (n_in[candidates] >= params.behind_share * n_in[candidates[best]]))
    if spills[best] > params.own_spill and behind.any():
        best = int(np.flatnonzero(behind)[np.argmax(n_in[candidates][behind])])
    chosen = candidates[best]
    spill = spills[best]
    mine = window.inside & (pieces == chosen)
    return _Piece(points[mine], flat_z[mine], bottom,
                  bool(spill <= params.max_spill) or level is None, nears, ground)


def _complete_depth(
    center: FloatArray, size: FloatArray, yaw: FloatArray, labels: Sequence[str],
    camera2map: FloatArray, params: LiftParams,
) -> tuple[FloatArray, FloatArray]:
    """The boxes (B,) with the footprint side along the line of sight made as deep as
    the object is likely to be where the depth saw only its front face: centres and
    sizes (B, 3).

    A face seen head-on (a bottle on a counter at the camera's height, a refrigerator's
    door) gives points of one depth, and the box of them is as thin as the sensor's
    noise: the object's depth behind its face is not measured. Where the camera is not
    ``top_view`` metres above the box's top (from above, the top shows how deep it is)
    and the side along the line of sight is less than ``thin_ratio`` of the side across
    it, it becomes the side
    across times the ratio of the class's typical footprint sides (``SIZE_PRIORS``; 1,
    a square footprint, for a class without one), and the box moves back by half the
    depth added: its near face stays where it was seen."""
    out_center, out_size = center.copy(), size.copy()
    view = center[:, :2] - camera2map[:2, 3]
    view /= np.maximum(np.linalg.norm(view, axis=1), 1e-9)[:, None]
    along_x = np.abs(np.cos(yaw) * view[:, 0] + np.sin(yaw) * view[:, 1]) >= np.sqrt(0.5)
    depth_axis = np.where(along_x, 0, 1)
    rows = np.arange(len(center))
    deep, wide = size[rows, depth_axis], size[rows, 1 - depth_axis]
    # seen from above, the top shows how deep the object is
    below_top = camera2map[2, 3] < center[:, 2] + 0.5 * size[:, 2] + params.top_view
    for b in np.flatnonzero((deep < params.thin_ratio * wide) & below_top).tolist():
        prior = SIZE_PRIORS.get(labels[b])
        ratio = 1.0 if prior is None else prior[1] / prior[0]
        depth = max(float(deep[b]), ratio * float(wide[b]))
        out_size[b, depth_axis[b]] = depth
        out_center[b, :2] += 0.5 * (depth - deep[b]) * view[b]
    return out_center, out_size


def _trim_depth_to_image(
    center: FloatArray, size: FloatArray, yaw: FloatArray, bbox: FloatArray,
    camera: Camera, camera2map: FloatArray, params: LiftParams,
) -> tuple[FloatArray, FloatArray]:
    """The boxes (B,) seen from above with the footprint side along the line of sight
    cut back, its near face kept, until their image's top comes down to the 2D box's
    (``bbox`` (B, 4)): centres and sizes (B, 3).

    Seen from above, the top of an object's image is its far top edge, so a box that
    reaches higher in the image than the detector's box of the whole object is too
    deep: the flood fill went on behind it (a second cup behind the first, the table
    top behind a bottle). Only by more than the slack of ``_fit_to_image``, and no
    shorter than the side across it: what the image cannot tell is the excess of a
    footprint longer along the line of sight than across it."""
    out_center, out_size = center.copy(), size.copy()
    top = center[:, 2] + 0.5 * size[:, 2]
    above = camera2map[2, 3] >= top + params.top_view
    slack = np.maximum(params.image_slack * (bbox[:, 3] - bbox[:, 1]), params.image_slack_px)
    rotation, translation = camera2map[:3, :3], camera2map[:3, 3]
    border = params.image_border * camera.height
    for b in np.flatnonzero(above & (bbox[:, 1] > border)).tolist():
        c, s = np.cos(yaw[b]), np.sin(yaw[b])
        axes = np.array([[c, s], [-s, c]])
        view = center[b, :2] - translation[:2]
        view /= max(float(np.linalg.norm(view)), 1e-9)
        k = 0 if abs(float(axes[0] @ view)) >= np.sqrt(0.5) else 1
        away = axes[k] * np.sign(float(axes[k] @ view))  # the depth axis, away from the camera
        deep, wide = float(size[b, k]), float(size[b, 1 - k])
        cut = np.arange(0.0, max(deep - wide, 0.0), _REACH_STEP)
        if cut.size < 2:
            continue
        depth = deep - cut  # (K,) candidate depths, the near face fixed
        mid = center[b, :2][None] + (0.5 * (depth - deep))[:, None] * away[None]
        along, across = np.array([1.0, 1.0, -1.0, -1.0]), np.array([1.0, -1.0, 1.0, -1.0])
        corners = (mid[:, None, :]
                   + (0.5 * depth[:, None, None] * along[None, :, None]) * away[None, None, :]
                   + (0.5 * wide * across[None, :, None]) * axes[1 - k][None, None, :])
        world = np.concatenate([corners, np.full((*corners.shape[:2], 1), top[b])], axis=2)
        q = (world - translation) @ rotation
        rows = camera.fy * q[..., 1] / np.maximum(q[..., 2], 1e-3) + camera.cy
        image_top = rows.min(axis=1)  # (K,)
        if image_top[0] >= bbox[b, 1] - slack[b]:
            continue
        fits = np.flatnonzero(image_top >= bbox[b, 1])
        j = int(fits[0]) if fits.size else depth.size - 1
        out_size[b, k] = depth[j]
        out_center[b, :2] = mid[j]
    return out_center, out_size


_REACH_STEP = 0.01  # metres: the resolution of ``_fit_to_image``'s search


def _fit_to_image(
    center: FloatArray, size: FloatArray, yaw: FloatArray, bbox: FloatArray,
    seen_bottom: BoolArray, ground: FloatArray, camera: Camera, camera2map: FloatArray,
    shape: tuple[int, ...], params: LiftParams,
) -> tuple[FloatArray, FloatArray]:
    """The boxes (B,) with their top raised and their bottom lowered so far as their
    image reaches the 2D boxes ``bbox`` (B, 4) vertically: centres and sizes (B, 3).

    The detector's box is the image of the whole object, while the depth shows only what
    faces the camera and is not hidden: a chair's back that the sensor misses, the bottom
    of a chair behind another. Where the 2D box reaches more than ``image_slack`` of its
    height beyond the box's image, the top (or the bottom) moves, by at most
    ``image_reach`` metres, to the least height at which the box's image reaches it. The
    bottom stays on a support seen under the object (``seen_bottom``) and never goes
    below ``ground`` (B,), the lowest height in sight; an edge of the 2D box within
    ``image_border`` of the image's height from its border says nothing (the object may
    go on beyond it).
    """
    height = shape[0]
    c, s = np.cos(yaw), np.sin(yaw)
    signs = _CORNER_SIGNS[::2, :2]  # the four footprint corners
    local = signs[None] * size[:, None, :2]  # (B, 4, 2)
    xy = np.stack([c[:, None] * local[..., 0] - s[:, None] * local[..., 1],
                   s[:, None] * local[..., 0] + c[:, None] * local[..., 1]], axis=2)
    xy = xy + center[:, None, :2]
    rotation, translation = camera2map[:3, :3], camera2map[:3, 3]
    flat = np.concatenate([xy, np.zeros((*xy.shape[:2], 1))], axis=2)
    q0 = (flat - translation) @ rotation  # (B, 4, 3) camera coordinates at height 0
    steps = np.arange(1, max(round(params.image_reach / _REACH_STEP), 1) + 1) * _REACH_STEP
    bottom = center[:, 2] - 0.5 * size[:, 2]
    top = center[:, 2] + 0.5 * size[:, 2]

    def rows_at(z: FloatArray, boxes: BoolArray) -> FloatArray:
        """Image rows (b, K, 4) of the footprint corners of ``boxes`` at heights z (b, K)."""
        q = q0[boxes, None, :, :] + z[:, :, None, None] * rotation[2][None, None, None, :]
        out: FloatArray = camera.fy * q[..., 1] / np.maximum(q[..., 2], 1e-3) + camera.cy
        return out

    def reach(boxes: BoolArray, start: FloatArray, direction: float) -> FloatArray:
        """For ``boxes``, the first height from ``start`` in ``direction`` at which the
        corners' image reaches the 2D box's top (up) or bottom (down) row; NaN where it
        never does within the reach."""
        edge = bbox[boxes, 1] if direction > 0 else bbox[boxes, 3]
        z = start[boxes, None] + direction * steps[None, :]
        rows = rows_at(z, boxes)
        extreme = rows.min(axis=2) if direction > 0 else rows.max(axis=2)
        hit = extreme <= edge[:, None] if direction > 0 else extreme >= edge[:, None]
        first = np.argmax(hit, axis=1)
        found = z[np.arange(len(z)), first]
        out: FloatArray = np.where(hit.any(axis=1), found, np.nan)
        return out

    now = rows_at(np.stack([bottom, top], axis=1), np.ones(len(center), bool))  # (B, 2, 4)
    slack = np.maximum(params.image_slack * (bbox[:, 3] - bbox[:, 1]), params.image_slack_px)
    border = params.image_border * height
    low_edge = (bbox[:, 1] > border) & (now[:, 1].min(axis=1) > bbox[:, 1] + slack)
    high_edge = ((bbox[:, 3] < height - border) & ~seen_bottom
                 & (now[:, 0].max(axis=1) < bbox[:, 3] - slack))
    new_top, new_bottom = top.copy(), bottom.copy()
    if low_edge.any():
        up = reach(low_edge, top, 1.0)
        new_top[low_edge] = np.where(np.isfinite(up), up, top[low_edge] + steps[-1])
    if high_edge.any():
        down = reach(high_edge, bottom, -1.0)
        down = np.where(np.isfinite(down), down, bottom[high_edge] - steps[-1])
        new_bottom[high_edge] = np.maximum(down, ground[high_edge])
    new_bottom = np.minimum(new_bottom, bottom)
    out_center, out_size = center.copy(), size.copy()
    out_center[:, 2] = 0.5 * (new_top + new_bottom)
    out_size[:, 2] = new_top - new_bottom
    return out_center, out_size


def prior_box(
    bbox: FloatArray, near: float, prior: tuple[float, float, float], camera: Camera,
    camera2map: FloatArray,
) -> tuple[FloatArray, FloatArray, float]:
    """The box of a class's typical size behind the visible surface: centred on the ray
    through the 2D box centre, half the prior's mean footprint side beyond the object's
    near surface at depth ``near``, with the camera's heading as yaw. The 2D box is the
    detector's box of the whole object, so where it is not cut by the image border its
    centre's ray holds however the depth region was wrong (joined to a neighbour, mostly
    hidden)."""
    z_c = near + 0.25 * (prior[0] + prior[1])
    u_c, v_c = 0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3])
    centroid = np.array([(u_c - camera.cx) * z_c / camera.fx,
                         (v_c - camera.cy) * z_c / camera.fy, z_c])
    rotation, translation = camera2map[:3, :3], camera2map[:3, 3]
    yaw, size = _quarter_turn(_heading(rotation), np.array(prior, dtype=np.float64))
    return rotation @ centroid + translation, size, yaw


def project_boxes(
    center: FloatArray, size: FloatArray, yaw: FloatArray, camera: Camera,
    camera2map: FloatArray,
) -> FloatArray:
    """The image boxes ``[u_min, v_min, u_max, v_max]`` (K, 4) of K map-frame boxes:
    the bounds of their 8 corners' projections (corners behind the camera are put just
    in front of it)."""
    world = box_corners(center, size, yaw)  # (K, 8, 3)
    rel = (world - camera2map[:3, 3]) @ camera2map[:3, :3]
    z = np.maximum(rel[..., 2], 1e-3)
    u = camera.fx * rel[..., 0] / z + camera.cx
    v = camera.fy * rel[..., 1] / z + camera.cy
    return np.stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)], axis=1)


def _prior_near(
    bbox: FloatArray, nears: FloatArray, prior: tuple[float, float, float], camera: Camera,
    camera2map: FloatArray,
) -> tuple[float, float] | None:
    """The near surface, among the candidate pieces' ``nears``, at which the prior box
    looks most like the 2D box, and that likeness (the intersection over union of the
    prior box's image with ``bbox``); None without a candidate. A class's typical box is
    as large in the image as the detector's box only at the object's own distance: the
    near surface of a neighbour in front, or of the wall behind, gives a box of the
    wrong size."""
    nears = nears[np.isfinite(nears)]
    if nears.size == 0:
        return None
    boxes = [prior_box(bbox, float(z), prior, camera, camera2map) for z in nears.tolist()]
    seen = project_boxes(np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes]),
                         np.array([b[2] for b in boxes]), camera, camera2map)
    iou = box_iou(seen, bbox)[:, 0]
    best = int(np.argmax(iou))
    return float(nears[best]), float(iou[best])


def size_plausible(
    label: str, size: FloatArray, params: LiftParams = LiftParams()
) -> bool:
    """Whether a box of ``size`` (3,) (footprint sides in any order, height) is within
    the factors of ``params`` of the typical size of ``label`` (True for a label
    without a prior). Sizes are floored at ``size_floor``, the height only for a class
    that is flatter than that: a flat box of a cup (the table under a cup that has no
    depth readings of its own) is no cup."""
    prior = SIZE_PRIORS.get(label)
    if prior is None or not np.all(np.isfinite(size)):
        return True
    floor = params.size_floor
    measured = np.maximum(np.array([max(size[0], size[1]), min(size[0], size[1])]), floor)
    typical = np.maximum(np.array(prior[:2]), floor)
    ratio = np.abs(np.log(measured / typical))
    low = floor if prior[2] < floor else 1e-3
    height = abs(np.log(max(float(size[2]), low) / max(prior[2], low)))
    return bool(ratio.max() <= np.log(params.footprint_ratio)
                and height <= np.log(params.height_ratio))


def _heading(rotation: FloatArray) -> float:
    """Yaw of the camera's x axis (right) in the map frame; its z axis if x is vertical."""
    x_axis = rotation[:, 0]
    if np.hypot(x_axis[0], x_axis[1]) < 1e-6:
        z_axis = rotation[:, 2]
        return float(np.arctan2(z_axis[1], z_axis[0]) - np.pi / 2)
    return float(np.arctan2(x_axis[1], x_axis[0]))


_CORNER_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)]
)


def paper_box(
    bbox: FloatArray, z_min: float, z_max: float, camera: Camera, camera2map: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """Seed 003's cuboid of one detection as a gravity-aligned box in the map frame.

    In the camera frame the cuboid is centred on the 2D box centre back-projected at the
    mean depth ``(z_min + z_max) / 2``, with extents ``Δu·z/fx``, ``Δv·z/fy`` and
    ``z_max − z_min``. The map's boxes turn about z only, so it is returned as the
    smallest box with the camera's heading as yaw that encloses the cuboid's 8 corners
    (the same box for a level camera). Returns ``center`` (3,), ``size`` (3,) metres and
    ``yaw`` in [-π/4, π/4) radians, map frame.
    """
    z_mean = 0.5 * (z_min + z_max)
    u_c, v_c = 0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3])
    centroid = np.array([(u_c - camera.cx) * z_mean / camera.fx,
                         (v_c - camera.cy) * z_mean / camera.fy, z_mean])
    extent = np.array([(bbox[2] - bbox[0]) * z_mean / camera.fx,
                       (bbox[3] - bbox[1]) * z_mean / camera.fy, z_max - z_min])
    rotation, translation = camera2map[:3, :3], camera2map[:3, 3]
    yaw = _heading(rotation)
    corners = (centroid + _CORNER_SIGNS * extent) @ rotation.T
    c, s = np.cos(yaw), np.sin(yaw)
    local = corners @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    size = local.max(axis=0) - local.min(axis=0)
    yaw, size = _quarter_turn(yaw, size)
    return rotation @ centroid + translation, size, yaw


def _quarter_turn(yaw: float, size: FloatArray) -> tuple[float, FloatArray]:
    """The same box with its yaw in [-π/4, π/4): a box at yaw a is the box at a − π/2
    with its x and y extents swapped."""
    turns = int(np.floor((yaw + np.pi / 4) / (np.pi / 2)))
    if turns % 2:
        size = size[[1, 0, 2]]
    return float(yaw - turns * np.pi / 2), size


def oriented_box(
    points: FloatArray, params: LiftParams
) -> tuple[FloatArray, FloatArray, float] | None:
    """A gravity-aligned box around an object's visible surface points.

    ``points`` (P, 3) map frame, z up, metres. A support surface under the object (see
    the module docstring) is removed and gives the bottom; the footprint is the
    minimum-area rectangle of trimmed extents over yaw. Returns ``center`` (3,), ``size``
    (3,) and ``yaw`` in [-π/4, π/4), or None with fewer than ``params.min_points``
    points.
    """
    if len(points) < params.min_points:
        return None
    on_support, bottom = _support(points[:, 2], params)
    return _fit_box(points if on_support is None else points[~on_support], bottom, params)


def _support(z: FloatArray, params: LiftParams) -> tuple[BoolArray | None, float | None]:
    """The points (P,) on a horizontal surface under the object, and its height; None
    and None when there is none (fewer than ``support_fraction`` of the points within
    ``support_tolerance`` of the lowest ones) or when nothing stands on it (fewer than
    ``min_points`` above it: a flat object, a book or a magazine, is its own surface)."""
    level, bottom = _support_level(z, params)
    if level is None:
        return None, None
    return z <= level, bottom


def _support_level(z: FloatArray, params: LiftParams) -> tuple[float | None, float]:
    """The height at or below which points are on the support surface of ``_support``
    and the surface's height, or None and NaN without one."""
    if z.size == 0:
        return None, float("nan")
    z_low = _trimmed_bounds(z, params.trim)[0]
    on_support = z <= z_low + params.support_tolerance
    n_support = int(on_support.sum())
    if (n_support < params.support_fraction * z.size
            or z.size - n_support < params.min_points):
        return None, float("nan")
    return float(z_low + params.support_tolerance), _median(z[on_support])


def _standing_part(points: FloatArray, bottom: float, params: LiftParams) -> FloatArray:
    """The points (P, 3) of an object standing on a support at height ``bottom`` that
    are higher than ``low_share`` of its height above it (all of them for an object
    lower than two ``support_tolerance``, or when fewer than ``min_points`` remain).
    What lies just above the support beside the object, a book behind a bottle, the
    edge of a rug, joins it in seed 003's flood fill and widens its footprint; the
    object stands higher."""
    if not np.isfinite(bottom) or len(points) < params.min_points:
        return points
    top = float(_trimmed_bounds(points[:, 2], params.trim)[1])
    if top - bottom < 2.0 * params.support_tolerance:
        return points
    keep = points[:, 2] >= bottom + params.low_share * (top - bottom)
    return points[keep] if np.count_nonzero(keep) >= params.min_points else points


def _surface_below(
    height: FloatArray, reach: FloatArray, top: float, params: LiftParams
) -> tuple[float | None, float]:
    """The highest horizontal surface among points of ``height`` (P,) at or below
    ``top``: the height at or below which points are on it and its height, or None and
    NaN. Heights are binned by ``support_tolerance`` from ``top`` down; a bin is a
    surface when it holds at least ``support_fraction`` of the points (and
    ``min_points``) and they run on away from the camera (``reach`` (P,), their
    horizontal distances from it, spread over at least ``support_depth`` metres and over
    twice their heights' spread): the lower edge of an upright face (a table top's front
    edge, a bottle or a chair cut by the 2D box's bottom) keeps one distance and spreads
    in height, so the surface is found below it (the table top, the floor)."""
    tol = params.support_tolerance
    below = height <= top
    if not below.any():
        return None, float("nan")
    h, r = height[below], reach[below]
    bins = np.floor((top - h) / tol).astype(np.int64)
    counts = np.bincount(bins)
    need = max(params.min_points, params.support_fraction * height.size)
    for b in np.flatnonzero(counts >= need).tolist():
        on = bins == b
        low, high = _trimmed_bounds(np.stack([r[on], h[on]]), 10.0)
        if high[0] - low[0] >= max(params.support_depth, 2.0 * (high[1] - low[1])):
            surface = _median(h[on])
            return float(surface + 0.5 * tol), surface
    return None, float("nan")


def _fit_box(
    points: FloatArray, bottom: float | None, params: LiftParams
) -> tuple[FloatArray, FloatArray, float] | None:
    """Centre (3,), size (3,) and yaw of the box of ``points`` (P, 3) standing on
    ``bottom`` (or on their own trimmed lowest height when None)."""
    if len(points) < params.min_points:
        return None
    center, size, yaw = _fit_boxes([points], np.array([np.nan if bottom is None else bottom]),
                                   params)
    return center[0], size[0], float(yaw[0])


def _fit_boxes(
    sets: Sequence[FloatArray], bottom: FloatArray, params: LiftParams
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The boxes of B point sets (P_b, 3) at once: centres (B, 3), sizes (B, 3), yaws (B,).

    ``bottom`` (B,) is each box's support height, NaN for none (then the trimmed lowest
    point). Every set is resampled to a fixed number of points spread over it, so that
    all boxes go through the same array operations: ``max_fit_points`` for the yaw
    search (the shape, not the detail), ``max_extent_points`` for the extents.
    """
    lengths = np.array([len(p) for p in sets], dtype=np.int64)
    flat = np.concatenate(sets)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    mean = np.add.reduceat(flat, starts, axis=0) / lengths[:, None]

    def sample(m: int) -> FloatArray:
        spread = np.arange(m) / max(m - 1, 1)
        index = starts[:, None] + (spread[None, :] * (lengths[:, None] - 1)).astype(np.int64)
        picked: FloatArray = flat[index] - mean[:, None, :]  # (B, m, 3) about the mean
        return picked

    yaw = _min_area_yaw(sample(params.max_fit_points)[..., :2], params)
    points = sample(params.max_extent_points)
    z_low, z_high = _trimmed_bounds(points[..., 2], params.trim)
    low_z = np.where(np.isnan(bottom), z_low, bottom - mean[:, 2])
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.stack([np.stack([c, s], axis=1), np.stack([-s, c], axis=1)], axis=1)  # (B,2,2)
    low, high = _trimmed_bounds(axes @ points[..., :2].transpose(0, 2, 1), params.trim)
    middle = 0.5 * (low + high)  # (B, 2) in the box frame
    center = mean + np.stack(
        [c * middle[:, 0] - s * middle[:, 1], s * middle[:, 0] + c * middle[:, 1],
         0.5 * (z_high + low_z)], axis=1,
    )
    size = np.stack([high[:, 0] - low[:, 0], high[:, 1] - low[:, 1],
                     np.maximum(z_high - low_z, 0.0)], axis=1)
    return center, size, yaw


def _median(values: NDArray[np.floating[Any]]) -> float:
    """Median of a 1-D array, without ``np.median``'s overhead."""
    n = values.size
    ordered = np.sort(values)
    return float(0.5 * (ordered[(n - 1) // 2] + ordered[n // 2]))


def _trimmed_bounds(values: FloatArray, trim: float) -> tuple[FloatArray, FloatArray]:
    """The ``trim``-th and ``(100 − trim)``-th percentiles along the last axis, nearest
    rank. (numpy's vectorised sort beats both ``np.percentile`` and a two-kth
    ``np.partition`` by several times on rows of this size.)"""
    n = values.shape[-1]
    low = int(np.floor(trim / 100.0 * (n - 1)))
    ordered = np.sort(values, axis=-1)
    return ordered[..., low], ordered[..., n - 1 - low]


_REFINE = np.linspace(-1.0, 1.0, 11)


def _min_area_yaw(xy: FloatArray, params: LiftParams) -> FloatArray:
    """Yaws (B,) in [-π/4, π/4) of the minimum-area rectangles of trimmed extents around
    B point sets ``xy`` (B, M, 2): a search over [0, π/2) in steps of ``yaw_step``, then
    around the best angle of each set."""

    def search(angles: FloatArray) -> FloatArray:  # (B, A) candidate angles
        c, s = np.cos(angles), np.sin(angles)
        # the box's x axis at every angle, then its y axis: (B, 2A, 2), projections (B, 2A, M)
        axes = np.concatenate([np.stack([c, s], axis=2), np.stack([-s, c], axis=2)], axis=1)
        low, high = _trimmed_bounds(axes @ xy.transpose(0, 2, 1), params.trim)
        extent = (high - low).reshape(len(xy), 2, -1)
        area = extent[:, 0] * extent[:, 1] + 1e-9 * (extent[:, 0] + extent[:, 1])
        best: FloatArray = angles[np.arange(len(xy)), np.argmin(area, axis=1)]
        return best

    coarse = np.arange(0.0, np.pi / 2, params.yaw_step)
    yaw = search(np.broadcast_to(coarse, (len(xy), coarse.size)))
    yaw = search(yaw[:, None] + _REFINE[None, :] * params.yaw_step)
    # the rectangle at yaw a is the one at a − π/2 with its sides swapped
    out: FloatArray = yaw - np.floor((yaw + np.pi / 4) / (np.pi / 2)) * (np.pi / 2)
    return out


def lift_frame(
    bboxes: FloatArray,
    confidence: FloatArray,
    depth: DepthImage,
    camera: Camera,
    camera2map: FloatArray,
    params: LiftParams = LiftParams(),
    labels: Sequence[str] | None = None,
) -> LiftedBoxes:
    """Lift the 2D detections of one frame to 3D boxes in the map frame (seed 003 III).

    Parameters
    ----------
    bboxes
        (N, 4) ``[u_min, v_min, u_max, v_max]`` pixels; boxes reaching outside the image
        are clipped to it.
    confidence
        (N,) detection confidences in [0, 1]; rows at or below
        ``params.min_confidence`` are not lifted (``LOW_CONFIDENCE``).
    depth
        (H, W) depth image along the optical axis: integer (metres = value /
        ``camera.depth_scale``) or float metres; 0 (or NaN) = no reading. Readings outside
        ``[camera.min_range, camera.max_range]`` are ignored.
    camera
        Pinhole intrinsics (pixels) and range (metres).
    camera2map
        (4, 4) transform from the camera's optical frame to the map frame (z up).
    params
        Thresholds and the estimate returned as ``center``/``size``/``yaw``.
    labels
        (N,) normalised class names, for the size check of ``partial``; without them only
        occlusion makes a box partial.

    Returns
    -------
    LiftedBoxes
        One row per input row, in order.
    """
    boxes = np.asarray(bboxes, dtype=np.float64).reshape(-1, 4)
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    if conf.shape[0] != boxes.shape[0]:
        raise LiftingError(f"{boxes.shape[0]} boxes but {conf.shape[0]} confidences")
    if not np.all(np.isfinite(boxes)):
        raise LiftingError("bboxes have non-finite entries")
    camera2map = check_camera2map(camera2map)
    image = np.asarray(depth)
    if image.ndim != 2:
        raise LiftingError(f"a depth image must have shape (H, W), got {image.shape}")
    metres = np.issubdtype(image.dtype, np.floating)
    if not metres and not (np.isfinite(camera.depth_scale) and camera.depth_scale > 0):
        raise LiftingError(f"depth_scale must be a positive number, got {camera.depth_scale}")
    n = boxes.shape[0]
    if labels is not None and len(labels) != n:
        raise LiftingError(f"{n} boxes but {len(labels)} labels")
    out = LiftedBoxes.empty(n)
    out.status[conf <= params.min_confidence] = LOW_CONFIDENCE
    rotation, translation = camera2map[:3, :3], camera2map[:3, 3]
    # (row, object points, support height, ground height)
    fits: list[tuple[int, FloatArray, float, float]] = []
    near = np.full(n, np.nan)  # depth of the object region's near surface
    nears: dict[int, FloatArray] = {}  # the near surfaces of every candidate piece
    clipped = np.full((n, 4), np.nan)  # the 2D boxes clipped to the image
    for row in np.flatnonzero(conf > params.min_confidence).tolist():
        crop = _crop(image, metres, camera.depth_scale, boxes[row], camera, params)
        if crop is None:
            continue
        z_min, seed = _seed(crop, params.near_fraction)
        # the flood fill: connected components of the threshold graph over the crop
        crop_labels = flood_labels(crop.z, crop.valid, params.theta).ravel()
        flat_z = crop.z.ravel()
        region = crop_labels == crop_labels[seed]
        z_max = float(flat_z[region].max())
        out.depth_min[row], out.depth_max[row] = z_min, z_max
        p_center, p_size, p_yaw = paper_box(crop.bbox, z_min, z_max, camera, camera2map)
        out.paper_center[row], out.paper_size[row], out.paper_yaw[row] = p_center, p_size, p_yaw
        out.center[row], out.size[row], out.yaw[row] = p_center, p_size, p_yaw
        out.status[row] = PAPER
        out.n_points[row] = int(region.sum())
        if params.method != "oriented":
            continue
        out.truncated[row] = _touches_border(crop.bbox, image.shape, params.border_margin)
        clipped[row] = crop.bbox
        pixels = np.flatnonzero(_object_region(crop_labels, crop, region, params))
        out.n_points[row] = pixels.size
        if pixels.size < params.min_points:
            out.occluded[row], near[row] = _occluded_share(crop, flat_z[pixels], params)
            continue
        window = _window(image, metres, camera.depth_scale, crop, camera, params, z_min)
        found = _piece(window, window.flat(pixels, crop.z.shape[1]), camera, rotation,
                       translation, params)
        out.contained[row] = found.contained
        out.occluded[row], near[row] = _occluded_share(crop, found.depths, params)
        nears[row] = found.nears
        out.n_points[row] = found.points.shape[0]
        if found.points.shape[0] < params.min_points:
            continue
        fits.append((row, _standing_part(found.points, found.bottom, params), found.bottom,
                     found.ground))
    if fits:
        # the oriented boxes of all the frame's detections at once
        rows = np.array([f[0] for f in fits], dtype=np.int64)
        bottom = np.array([f[2] for f in fits])
        center, size, yaw = _fit_boxes([f[1] for f in fits], bottom, params)
        if labels is not None:
            center, size = _complete_depth(center, size, yaw,
                                           [str(labels[r]) for r in rows.tolist()],
                                           camera2map, params)
        # a box standing on a support reaches as far as the 2D box (a flat object's
        # image is its footprint's: it has no height to find); the support hides nothing
        # of the object's bottom unless something stands in front
        standing = np.flatnonzero(np.isfinite(bottom))
        center[standing], size[standing] = _trim_depth_to_image(
            center[standing], size[standing], yaw[standing], clipped[rows[standing]], camera,
            camera2map, params)
        seen_bottom = out.occluded[rows[standing]] <= params.hidden_bottom
        center[standing], size[standing] = _fit_to_image(
            center[standing], size[standing], yaw[standing], clipped[rows[standing]],
            seen_bottom, np.array([f[3] for f in fits])[standing], camera, camera2map,
            image.shape, params)
        out.center[rows], out.size[rows], out.yaw[rows] = center, size, yaw
        out.status[rows] = ORIENTED
    if n:
        lifted = out.lifted
        partial = lifted & ((out.occluded > params.max_occluded) | ~out.contained)
        if labels is not None:
            for row in np.flatnonzero(lifted).tolist():
                if not size_plausible(str(labels[row]), out.size[row], params):
                    partial[row] = True
                prior = SIZE_PRIORS.get(str(labels[row]))
                if (params.prior_boxes and partial[row] and not out.truncated[row]
                        and prior is not None
                        and np.isfinite(near[row])):
                    best = _prior_near(
                        clipped[row], np.concatenate([[near[row]], nears.get(row, [])]),
                        prior, camera, camera2map)
                    if best is not None:
                        out.center[row], out.size[row], out.yaw[row] = prior_box(
                            clipped[row], best[0], prior, camera, camera2map)
                        out.status[row], out.prior_fit[row] = PRIOR, best[1]
        out.partial[:] = partial
    return out


def lift_frames(
    bboxes: FloatArray,
    confidence: FloatArray,
    frame: IntArray,
    depths: Sequence[DepthImage | None],
    cameras: Sequence[Camera],
    camera_index: IntArray,
    camera2map: FloatArray,
    params: LiftParams = LiftParams(),
) -> LiftedBoxes:
    """Lift the 2D detections of many frames; rows come back in the input order.

    ``bboxes`` (N, 4), ``confidence`` (N,) and ``frame`` (N,) index the F frames, whose
    ``depths`` (F,) are images or None (no depth: its detections are ``NO_DEPTH``),
    ``camera_index`` (F,) index ``cameras`` and ``camera2map`` is (F, 4, 4).
    """
    boxes = np.asarray(bboxes, dtype=np.float64).reshape(-1, 4)
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    frame = np.asarray(frame, dtype=np.int64).reshape(-1)
    if not (boxes.shape[0] == conf.shape[0] == frame.shape[0]):
        raise LiftingError("bboxes, confidence and frame must have the same length")
    poses = np.asarray(camera2map, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(depths):
        raise LiftingError(
            f"camera2map must be (F, 4, 4) for {len(depths)} depth images, got {poses.shape}"
        )
    if frame.size and (frame.min() < 0 or frame.max() >= len(depths)):
        raise LiftingError("frame indexes outside the depth images")
    order = np.argsort(frame, kind="stable")
    starts = np.searchsorted(frame[order], np.arange(len(depths) + 1))
    parts: list[LiftedBoxes] = []
    for f in np.flatnonzero(np.diff(starts)).tolist():
        rows = order[starts[f]:starts[f + 1]]
        image = depths[f]
        if image is None:
            part = LiftedBoxes.empty(rows.size)
            part.status[conf[rows] <= params.min_confidence] = LOW_CONFIDENCE
        else:
            part = lift_frame(boxes[rows], conf[rows], image,
                              cameras[int(camera_index[f])], poses[f], params)
        parts.append(part)
    lifted = LiftedBoxes.concatenate(parts)
    inverse = np.empty_like(order)
    inverse[order] = np.arange(order.size)
    return lifted.take(inverse) if len(lifted) else LiftedBoxes.empty(0)


def to_detections(
    lifted: LiftedBoxes,
    frame: IntArray,
    label: NDArray[np.str_],
    confidence: FloatArray,
) -> tuple[Detections, IntArray]:
    """The lifted rows as map-frame ``Detections`` (what tracking takes), in input order.

    ``frame``, ``label`` (normalised names) and ``confidence`` are (N,) and row-aligned
    with ``lifted``. Returns the detections and the input rows (K,) that they come from;
    rows that were not lifted (``LOW_CONFIDENCE``, ``NO_DEPTH``) are left out.
    """
    rows = np.flatnonzero(lifted.lifted).astype(np.int64)
    return Detections(
        frame=np.asarray(frame, dtype=np.int64)[rows],
        label=np.asarray(label, dtype=str)[rows],
        confidence=np.asarray(confidence, dtype=np.float64)[rows],
        center=lifted.center[rows].copy(),
        size=lifted.size[rows].copy(),
        yaw=lifted.yaw[rows].copy(),
    ), rows
