"""A session manifest as columns, checked column by column: the fast path of an upload.

Validating 50 000 detections one pydantic model at a time costs about a second; the same
checks run on whole columns (a list comprehension to pull a field out of every frame or
detection, a set of its types, then numpy) cost a tenth of that. ``fast_columns`` builds
the columns of a manifest straight from ``orjson`` and checks them against what the
models of app.manifest accept. It is a shortcut, never a judge: as soon as it meets
anything it cannot vouch for (a bool or a numeric string where a number goes, a missing
key, a value out of range, a label whose whitespace pydantic might strip differently) it
answers None, and the careful path (pydantic, then ``model_columns``) decides, wording
the error with its field location.

The cross-field checks (time order, known cameras, 2D boxes inside their image) and the
capability checks (files in the bundle, server-side detection, 2D-only detections) run on
the columns, so both paths share them and word them alike.
"""

from __future__ import annotations

from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass
from datetime import datetime
from itertools import chain
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray
from pydantic import ValidationError

from app.domain.geometry import QUATERNION_TOLERANCE
from app.domain.labels import normalise_label
from app.gcpause import collector_paused
from app.manifest import ManifestIssue, SessionManifest
from app.session_arrays import FloatArray, IntArray, SessionArrays, cameras_of, from_manifest

MAX_ISSUES = 20
"""After the frame that brings the issues to this many, the checks stop (as they did per
frame on the models): an answer names the first problems, not ten thousand of them."""

_NUMBER = frozenset({int, float})  # exactly: bool is an int to Python, not to the fast path
_TEXT_OR_NULL = frozenset({str, type(None)})
_LIST_OR_NULL = frozenset({list, type(None)})
_DICT_OR_NULL = frozenset({dict, type(None)})
_ASCII_SPACE = " \t\n\r\x0b\x0c"  # whitespace to both Python and pydantic's strip
_QUATERNION_MARGIN = 1e-9  # norms this close to the tolerance are left to the models


@dataclass(frozen=True)
class ManifestHeader:
    """Everything of a manifest but its frames and cameras (those are in the columns)."""

    name: str
    robot: str
    started_at: datetime
    ended_at: datetime
    cloud: str | None

    @classmethod
    def of(cls, manifest: SessionManifest) -> ManifestHeader:
        return cls(manifest.name, manifest.robot, manifest.started_at, manifest.ended_at,
                   manifest.cloud)


@dataclass(frozen=True)
class ManifestColumns:
    """A manifest whose fields are valid, as its header and its columns.

    ``arrays.frame_camera`` is -1 for a frame whose camera is not in ``cameras``;
    ``unknown_cameras`` keeps those names (frame index to name) for the error message.
    ``consistency_issues`` is empty only when there is no such frame.
    """

    header: ManifestHeader
    arrays: SessionArrays
    unknown_cameras: Mapping[int, str]


class _Unsure(Exception):
    """The fast path cannot vouch for the input: the careful path decides."""


def _require(condition: bool | np.bool_) -> None:
    if not condition:
        raise _Unsure


# ------------------------------------------------------------------ the careful path


def model_columns(manifest: SessionManifest) -> ManifestColumns:
    """The columns of a manifest that pydantic validated (the careful path)."""
    unknown = {i: f.camera for i, f in enumerate(manifest.frames)
               if f.camera not in manifest.cameras}
    return ManifestColumns(ManifestHeader.of(manifest), from_manifest(manifest), unknown)


# ------------------------------------------------------------------ the fast path


def fast_columns(raw: bytes) -> ManifestColumns | None:
    """The columns of the manifest ``raw``, or None when the careful path must decide.

    Returns columns only for a manifest that ``SessionManifest.model_validate`` accepts,
    and then exactly the columns ``model_columns`` builds from it. The cyclic collector is
    paused: parsing allocates millions of acyclic objects (see app.gcpause).
    """
    with collector_paused():
        try:
            data = orjson.loads(raw)
        except orjson.JSONDecodeError:
            return None
        return columns_of(data)


def columns_of(data: Any) -> ManifestColumns | None:
    """The columns of a parsed manifest (JSON values: dict, list, str, int, float, bool,
    None), or None when the careful path must decide; as ``fast_columns``."""
    try:
        return _columns(data)
    except _Unsure:
        return None


def _columns(data: Any) -> ManifestColumns:
    _require(type(data) is dict)
    frames = data.get("frames")
    _require(type(frames) is list)
    try:  # everything but the frames, by the models themselves
        head = SessionManifest.model_validate({**data, "frames": []})
    except ValidationError as exc:
        raise _Unsure from exc
    _require(set(map(type, frames)) <= {dict})
    names, cameras = cameras_of(head)
    frame_camera, unknown = _camera_index(_texts([f.get("camera") for f in frames], 64), names)
    detections = [f.get("detections") for f in frames]
    _require(set(map(type, detections)) <= _LIST_OR_NULL)
    counts = [len(d) if d is not None else 0 for d in detections]
    dets = list(chain.from_iterable(d for d in detections if d))
    _require(_all_dicts(dets))
    position, orientation = _poses([f.get("pose") for f in frames])
    t = _numbers([f.get("t") for f in frames])
    _require((t >= 0).all())
    raw_labels, labels = _labels([d.get("label") for d in dets])
    arrays = SessionArrays(
        camera_names=names,
        cameras=cameras,
        frame_t=t,
        frame_camera=frame_camera,
        frame_position=position,
        frame_orientation=orientation,
        frame_rgb=_optional_texts([f.get("rgb") for f in frames], 512),
        frame_depth=_optional_texts([f.get("depth") for f in frames], 512),
        frame_detected=np.array([d is not None for d in detections], dtype=bool),
        det_frame=np.repeat(np.arange(len(frames), dtype=np.int64), counts),
        det_label=labels,
        det_raw_label=raw_labels,
        **_detection_numbers(dets),
    )
    return ManifestColumns(ManifestHeader.of(head), arrays, unknown)


def _all_dicts(values: list[Any]) -> bool:
    return set(map(type, values)) <= {dict}


def _numbers(values: list[Any]) -> FloatArray:
    """Exact ints and floats (no bool, no numeric string, no null), finite, as float64."""
    _require(set(map(type, values)) <= _NUMBER)
    try:
        out = np.array(values, dtype=np.float64)
    except OverflowError as exc:
        raise _Unsure from exc
    _require(np.isfinite(out).all())
    return out


def _vectors(values: list[Any], width: int) -> FloatArray:
    """Lists of exactly ``width`` numbers as an (n, width) array."""
    _require(set(map(type, values)) <= {list})
    _require(set(map(len, values)) <= {width})
    return _numbers(list(chain.from_iterable(values))).reshape(-1, width)


def _texts(values: list[Any], max_length: int) -> list[str]:
    """Strings of 1 to ``max_length`` characters (not stripped: the models do not)."""
    _require(set(map(type, values)) <= {str})
    lengths = set(map(len, values))
    _require(not lengths or (min(lengths) >= 1 and max(lengths) <= max_length))
    return values


def _optional_texts(values: list[Any], max_length: int) -> tuple[str | None, ...]:
    """Strings of 1 to ``max_length`` characters or null (a missing key is null)."""
    _require(set(map(type, values)) <= _TEXT_OR_NULL)
    _texts([v for v in values if v is not None], max_length)
    return tuple(values)


def _camera_index(cameras: list[str], names: tuple[str, ...]) -> tuple[IntArray, dict[int, str]]:
    """Each frame's camera as an index into ``names``, -1 (and named) when not there."""
    index = {name: i for i, name in enumerate(names)}
    out = np.array([index.get(c, -1) for c in cameras], dtype=np.int64)
    unknown = {int(i): cameras[i] for i in np.flatnonzero(out < 0)}
    return out, unknown


def _poses(poses: list[Any]) -> tuple[FloatArray, FloatArray]:
    """Positions (F, 3) and unit quaternions (F, 4) of the frames' poses."""
    _require(_all_dicts(poses))
    position = _vectors([p.get("position") for p in poses], 3)
    q = _vectors([p.get("orientation") for p in poses], 4)
    with np.errstate(over="ignore"):  # a norm beyond a double is inf, and refused
        # the models' sum of squares, in their order: the same rounding
        norm = np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2])
                       + q[:, 3] * q[:, 3])
    _require((np.abs(norm - 1.0) < QUATERNION_TOLERANCE - _QUATERNION_MARGIN).all())
    return position, q


def _plain(char: str) -> bool:
    """Printable ASCII other than space: whitespace to no definition of it."""
    return "!" <= char <= "~"


def _labels(values: list[Any]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Labels stripped as the models strip them (1 to 64 characters), and normalised.

    pydantic strips Unicode whitespace, Python's ``str.strip`` a slightly different set
    (``\\x1c``, say); only ASCII whitespace is stripped here, and a label that would
    still begin or end with anything but printable ASCII is left to the models. Labels
    repeat (a few dozen classes), so each distinct one is looked at once.
    """
    _require(set(map(type, values)) <= {str})
    stripped: dict[str, str] = {}
    for label in set(values):
        s = label.strip(_ASCII_SPACE)
        _require(1 <= len(s) <= 64 and _plain(s[0]) and _plain(s[-1]))
        stripped[label] = s
    raw = values if all(k == v for k, v in stripped.items()) else [stripped[v] for v in values]
    canonical = {s: normalise_label(s) for s in stripped.values()}
    return tuple(raw), tuple(canonical[s] for s in raw)


def _detection_numbers(dets: list[dict[str, Any]]) -> dict[str, FloatArray]:
    """confidence, bbox (NaN when absent), box3d centre, size and yaw (NaN when absent)."""
    n = len(dets)
    confidence = _numbers([d.get("confidence") for d in dets])
    _require(((confidence >= 0.0) & (confidence <= 1.0)).all())
    bboxes = [d.get("bbox") for d in dets]
    boxes = [d.get("box3d") for d in dets]
    _require(set(map(type, bboxes)) <= _LIST_OR_NULL)
    _require(set(map(type, boxes)) <= _DICT_OR_NULL)
    has_bbox = np.array([b is not None for b in bboxes], dtype=bool)
    has_box = np.array([b is not None for b in boxes], dtype=bool)
    _require((has_bbox | has_box).all())
    bbox = np.full((n, 4), np.nan)
    if has_bbox.any():
        given = _vectors([b for b in bboxes if b is not None], 4)
        _require(((given[:, 0] <= given[:, 2]) & (given[:, 1] <= given[:, 3])).all())
        bbox[has_bbox] = given
    center, size, yaw = np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan)
    if has_box.any():
        present = [b for b in boxes if b is not None]
        center[has_box] = _vectors([b.get("center") for b in present], 3)
        sizes = _vectors([b.get("size") for b in present], 3)
        _require((sizes > 0).all())
        size[has_box] = sizes
        yaw[has_box] = _numbers([b.get("yaw", 0.0) for b in present])
    return {"det_confidence": confidence, "det_bbox": bbox, "det_center": center,
            "det_size": size, "det_yaw": yaw}


# ------------------------------------------------------------------ shared checks


def _kept_frames(issues_before: int, per_frame: NDArray[np.int64],
                 stoppable: NDArray[np.bool_] | None = None) -> int:
    """How many leading frames the checks look at: up to and including the first frame
    (among ``stoppable`` ones) after which there are ``MAX_ISSUES`` issues or more."""
    total = issues_before + np.cumsum(per_frame)
    stop = total >= MAX_ISSUES
    if stoppable is not None:
        stop &= stoppable
    hits = np.flatnonzero(stop)
    return int(hits[0]) + 1 if hits.size else int(per_frame.size)


def _per_frame(det_frame: IntArray, flagged: NDArray[np.bool_], n_frames: int,
               ) -> NDArray[np.int64]:
    """How many flagged detections each frame has."""
    return np.bincount(det_frame[flagged], minlength=n_frames).astype(np.int64)


def _frame_issues(per_frame: NDArray[np.int64], kept: int, det_frame: IntArray,
                  flagged: NDArray[np.bool_],
                  issues_of: Callable[[int, list[tuple[int, int]]], list[ManifestIssue]],
                  ) -> list[ManifestIssue]:
    """``issues_of(frame, [(j, k), ...])`` for every kept frame that has issues, in frame
    order; ``j`` numbers a flagged detection in its frame, ``k`` in the session."""
    flagged_at = np.flatnonzero(flagged)
    flagged_frame = det_frame[flagged_at]
    issues: list[ManifestIssue] = []
    for i in np.flatnonzero(per_frame[:kept] > 0).tolist():
        first = int(np.searchsorted(det_frame, i))
        lo, hi = np.searchsorted(flagged_frame, [i, i + 1])
        issues += issues_of(i, [(k - first, k) for k in flagged_at[lo:hi].tolist()])
    return issues


def consistency_issues(columns: ManifestColumns) -> list[ManifestIssue]:
    """Cross-field checks: time order, known cameras, 2D boxes inside their image."""
    header, a = columns.header, columns.arrays
    issues: list[ManifestIssue] = []
    if header.ended_at < header.started_at:
        issues.append(ManifestIssue("ended_at", "time_order", "ended_at is before started_at"))
    duration = (header.ended_at - header.started_at).total_seconds()
    t = a.frame_t
    previous = np.maximum.accumulate(np.concatenate(([0.0], t)))[:-1]
    backwards = t < previous
    late = ~backwards & (t > duration + 1.0)
    unknown = a.frame_camera < 0
    outside = _bbox_outside(a)
    per_frame = (backwards.astype(np.int64) + late + unknown
                 + _per_frame(a.det_frame, outside, a.n_frames))
    kept = _kept_frames(len(issues), per_frame, ~unknown)

    def issues_of(i: int, dets: list[tuple[int, int]]) -> list[ManifestIssue]:
        out: list[ManifestIssue] = []
        if backwards[i]:
            out.append(ManifestIssue(
                f"frames[{i}].t", "time_order",
                f"time goes backwards: t = {float(t[i])} after {float(previous[i])}",
            ))
        elif late[i]:
            out.append(ManifestIssue(
                f"frames[{i}].t", "time_order",
                f"t = {float(t[i])} s is after ended_at ({duration:.1f} s after started_at)",
            ))
        if unknown[i]:
            out.append(ManifestIssue(
                f"frames[{i}].camera", "unknown_camera",
                f"camera {columns.unknown_cameras[i]!r} is not in cameras",
            ))
            return out
        camera = a.cameras[int(a.frame_camera[i])]
        for j, k in dets:
            out.append(ManifestIssue(
                f"frames[{i}].detections[{j}].bbox", "bbox_outside_image",
                f"bbox {a.det_bbox[k].tolist()} is outside the "
                f"{camera.width}x{camera.height} image",
            ))
        return out

    return issues + _frame_issues(per_frame, kept, a.det_frame, outside, issues_of)


def _bbox_outside(a: SessionArrays) -> NDArray[np.bool_]:
    """Detections of a frame with a known camera whose 2D box leaves the image."""
    if not a.n_detections:
        return np.zeros(0, dtype=bool)
    camera = a.frame_camera[a.det_frame]
    known: NDArray[np.bool_] = camera >= 0
    which = np.where(known, camera, 0)
    width = np.array([c.width for c in a.cameras], dtype=np.float64)[which]
    height = np.array([c.height for c in a.cameras], dtype=np.float64)[which]
    u0, v0, u1, v1 = a.det_bbox.T
    with np.errstate(invalid="ignore"):
        out: NDArray[np.bool_] = (u0 < 0) | (v0 < 0) | (u1 > width) | (v1 > height)
    out &= known & ~np.isnan(u0)
    return out


def capability_issues(columns: ManifestColumns, files: Container[str] | None,
                      detector_configured: bool) -> list[ManifestIssue]:
    """What this server cannot process: files the bundle lacks (``files`` is None for a
    bare JSON manifest), frames asking for server-side detection when no detector is
    configured (or without their image: a bare manifest), 2D-only detections without a
    depth image to lift them with (none in a bare manifest)."""
    a = columns.arrays
    n = a.n_frames
    has_rgb = np.array([p is not None for p in a.frame_rgb], dtype=bool)
    missing_rgb = _missing(a.frame_rgb, files)
    missing_depth = _missing(a.frame_depth, files)
    # the images come only in a bundle: a bare JSON manifest names files it cannot send
    bare = files is None
    asks = ~a.frame_detected & has_rgb & (bare or not detector_configured)
    # a 2D-only detection (no box3d) is lifted by the worker with the frame's depth
    flat = np.isnan(a.det_center[:, 0])
    if not bare:
        flat &= np.array([a.frame_depth[f] is None for f in a.det_frame.tolist()], dtype=bool)
    per_frame = (missing_rgb.astype(np.int64) + missing_depth + asks
                 + _per_frame(a.det_frame, flat, n))
    kept = _kept_frames(0, per_frame)

    def issues_of(i: int, dets: list[tuple[int, int]]) -> list[ManifestIssue]:
        out: list[ManifestIssue] = []
        for name, paths, missing in (("rgb", a.frame_rgb, missing_rgb),
                                     ("depth", a.frame_depth, missing_depth)):
            if missing[i]:
                out.append(ManifestIssue(f"frames[{i}].{name}", "missing_file",
                                         f"file {paths[i]!r} is not in the bundle"))
        if asks[i] and not detector_configured:
            out.append(ManifestIssue(
                f"frames[{i}].detections", "no_detector",
                "this frame asks for server-side detection, but no detector is configured "
                "(OBJMAP_DETECTOR_MODEL)",
            ))
        elif asks[i]:
            out.append(ManifestIssue(
                f"frames[{i}].rgb", "file_required",
                "server-side detection needs the rgb image: send the session as a bundle",
            ))
        for j, _ in dets:
            where = f"frames[{i}].detections[{j}].box3d"
            if a.frame_depth[i] is None:
                out.append(ManifestIssue(where, "depth_required",
                                         "a 2D-only detection needs the frame's depth image"))
            else:
                out.append(ManifestIssue(where, "file_required", "a 2D-only detection is "
                                         "lifted with the depth image: send a bundle"))
        return out

    issues = _frame_issues(per_frame, kept, a.det_frame, flat, issues_of)
    cloud = columns.header.cloud
    if cloud is not None and files is not None and cloud not in files:
        issues.append(ManifestIssue("cloud", "missing_file",
                                    f"file {cloud!r} is not in the bundle"))
    return issues


def _missing(paths: tuple[str | None, ...], files: Container[str] | None) -> NDArray[np.bool_]:
    if files is None:
        return np.zeros(len(paths), dtype=bool)
    return np.array([p is not None and p not in files for p in paths], dtype=bool)

