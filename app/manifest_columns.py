"""A session manifest as columns, checked column by column: the fast path of an upload.

Validating 50 000 detections one pydantic model at a time costs about a second; the same
checks run on whole columns cost a tenth of that. ``fast_columns`` builds the columns of
a manifest and checks them against what the models of app.manifest accept. A manifest of
the contract's fields alone is decoded by msgspec straight into typed frames (field types
and vector lengths checked in C, no dict per detection); one with fields msgspec does not
know is parsed by orjson and its columns pulled out of the dicts, each field's types
checked by a set of them. Either way the values are then checked on whole numpy columns.
It is a shortcut, never a judge: as soon as it meets anything it cannot vouch for (a bool
or a numeric string where a number goes, a missing key, a value out of range, a label
whose whitespace pydantic might strip differently) it answers None, and the careful path
(pydantic, then ``model_columns``) decides, wording the error with its field location.

The cross-field checks (time order, known cameras, 2D boxes inside their image) and the
capability checks (files in the bundle, server-side detection, 2D-only detections) run on
the columns, so both paths share them and word them alike.
"""

from __future__ import annotations

from collections.abc import Callable, Container, Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from itertools import chain
from typing import Any

import msgspec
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


class _Box(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0


class _Detection(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    label: str
    confidence: float
    bbox: tuple[float, float, float, float] | None = None
    box3d: _Box | None = None


class _Pose(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


class _Frame(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    t: float
    camera: str
    pose: _Pose
    rgb: str | None = None
    depth: str | None = None
    detections: list[_Detection] | None = None


_Part = msgspec.Raw | msgspec.UnsetType


class _Manifest(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    """The manifest's frames typed; everything else kept as raw JSON, for orjson and the
    models (exactly what the careful path parses them as)."""

    frames: list[_Frame]
    format: _Part = msgspec.UNSET
    name: _Part = msgspec.UNSET
    robot: _Part = msgspec.UNSET
    started_at: _Part = msgspec.UNSET
    ended_at: _Part = msgspec.UNSET
    cameras: _Part = msgspec.UNSET
    cloud: _Part = msgspec.UNSET


_DECODER = msgspec.json.Decoder(_Manifest)
_HEADER = tuple(f for f in _Manifest.__struct_fields__ if f != "frames")


def fast_columns(raw: bytes) -> ManifestColumns | None:
    """The columns of the manifest ``raw``, or None when the careful path must decide.

    Returns columns only for a manifest that ``SessionManifest.model_validate`` accepts,
    and then exactly the columns ``model_columns`` builds from it. A manifest with only
    the contract's fields is decoded by msgspec straight into typed frames (types and
    vector lengths checked in C); one with extra fields, or anything msgspec refuses,
    is parsed by orjson and its columns pulled out of the dicts (``columns_of``). The
    cyclic collector is paused: parsing allocates millions of acyclic objects (see
    app.gcpause).
    """
    with collector_paused():
        try:
            typed = None if _long_number(raw) else _DECODER.decode(raw)
        except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
            typed = None  # msgspec nests as deep as Python's recursion limit, orjson 1024
        if typed is not None:
            try:
                return _checked(_typed_fields(typed))
            except (_Unsure, orjson.JSONDecodeError):
                return None
        try:
            data = orjson.loads(raw)
        except orjson.JSONDecodeError:
            return None
        return columns_of(data)


_DIGITS = bytes(48 if 48 <= b <= 57 else 32 for b in range(256))  # a digit stays, else " "
_LONG_RUN = b"0" * 385


def _long_number(raw: bytes) -> bool:
    """Whether ``raw`` may hold a number of more than 768 significant digits (a run of
    385 digits): orjson rounds an exact tie between two doubles written that long the
    other way from msgspec (which is right), and the careful path parses with orjson.
    Such a body takes the dicts' route; the test costs about 7 ms for 10 MB."""
    return _LONG_RUN in raw.translate(_DIGITS)


def columns_of(data: Any) -> ManifestColumns | None:
    """The columns of a parsed manifest (JSON values: dict, list, str, int, float, bool,
    None), or None when the careful path must decide; as ``fast_columns``."""
    try:
        return _checked(_dict_fields(data))
    except _Unsure:
        return None


@dataclass(frozen=True)
class _Fields:
    """A manifest's fields as columns, their types checked, their values not yet.

    Detection columns hold NaN where an optional box is absent (``has_bbox``,
    ``has_box`` say where one is given).
    """

    head: SessionManifest
    t: FloatArray
    camera: list[str]
    position: FloatArray
    orientation: FloatArray
    rgb: list[str | None]
    depth: list[str | None]
    detected: NDArray[np.bool_]
    counts: list[int]
    label: list[str]
    confidence: FloatArray
    has_bbox: NDArray[np.bool_]
    bbox: FloatArray
    has_box: NDArray[np.bool_]
    center: FloatArray
    size: FloatArray
    yaw: FloatArray


def _header(parts: dict[str, Any]) -> SessionManifest:
    """Everything but the frames, validated by the models themselves."""
    try:
        return SessionManifest.model_validate({**parts, "frames": []})
    except ValidationError as exc:
        raise _Unsure from exc


def _floats(values: Iterable[float], count: int) -> FloatArray:
    return np.fromiter(values, dtype=np.float64, count=count)


def _given(values: list[Any]) -> tuple[NDArray[np.bool_], list[Any]]:
    """Where an optional value is given (not null), and those values."""
    return (np.array([v is not None for v in values], dtype=bool),
            [v for v in values if v is not None])


def _scattered(has_bbox: NDArray[np.bool_], bbox: FloatArray, has_box: NDArray[np.bool_],
               center: FloatArray, size: FloatArray, yaw: FloatArray) -> dict[str, Any]:
    """``_Fields``' box columns: the given boxes at their detections, NaN elsewhere."""
    n = has_bbox.size

    def at(given: NDArray[np.bool_], values: FloatArray) -> FloatArray:
        out = np.full((n, *values.shape[1:]), np.nan)
        out[given] = values
        return out

    return {"has_bbox": has_bbox, "bbox": at(has_bbox, bbox), "has_box": has_box,
            "center": at(has_box, center), "size": at(has_box, size), "yaw": at(has_box, yaw)}


def _typed_fields(m: _Manifest) -> _Fields:
    """The columns of a manifest msgspec decoded (its types are already checked)."""
    head = _header({name: orjson.loads(bytes(part)) for name in _HEADER
                    if isinstance(part := getattr(m, name), msgspec.Raw)})
    frames = m.frames
    n_frames = len(frames)
    poses = [f.pose for f in frames]
    lists = [f.detections for f in frames]
    dets = list(chain.from_iterable(d for d in lists if d))
    n = len(dets)
    bboxes = [d.bbox for d in dets]
    boxes = [d.box3d for d in dets]
    has_bbox, given_bboxes = _given(bboxes)
    has_box, given = _given(boxes)
    k = len(given)
    boxes_at = _scattered(
        has_bbox,
        _floats(chain.from_iterable(given_bboxes), 4 * len(given_bboxes)).reshape(-1, 4),
        has_box,
        _floats(chain.from_iterable(b.center for b in given), 3 * k).reshape(-1, 3),
        _floats(chain.from_iterable(b.size for b in given), 3 * k).reshape(-1, 3),
        _floats((b.yaw for b in given), k),
    )
    return _Fields(
        head=head,
        t=_floats((f.t for f in frames), n_frames),
        camera=[f.camera for f in frames],
        position=_floats(chain.from_iterable(p.position for p in poses),
                         3 * n_frames).reshape(-1, 3),
        orientation=_floats(chain.from_iterable(p.orientation for p in poses),
                            4 * n_frames).reshape(-1, 4),
        rgb=[f.rgb for f in frames],
        depth=[f.depth for f in frames],
        detected=np.array([d is not None for d in lists], dtype=bool),
        counts=[len(d) if d is not None else 0 for d in lists],
        label=[d.label for d in dets],
        confidence=_floats((d.confidence for d in dets), n),
        **boxes_at,
    )


def _dict_fields(data: Any) -> _Fields:
    """The columns of a manifest orjson parsed, each field's types checked."""
    _require(type(data) is dict)
    frames = data.get("frames")
    _require(type(frames) is list)
    head = _header(data)
    _require(_all_dicts(frames))
    lists = [f.get("detections") for f in frames]
    _require(set(map(type, lists)) <= _LIST_OR_NULL)
    dets = list(chain.from_iterable(d for d in lists if d))
    _require(_all_dicts(dets))
    poses = [f.get("pose") for f in frames]
    _require(_all_dicts(poses))
    bboxes = [d.get("bbox") for d in dets]
    boxes = [d.get("box3d") for d in dets]
    _require(set(map(type, bboxes)) <= _LIST_OR_NULL)
    _require(set(map(type, boxes)) <= _DICT_OR_NULL)
    has_bbox, given_bboxes = _given(bboxes)
    has_box, given = _given(boxes)
    boxes_at = _scattered(
        has_bbox, _vectors(given_bboxes, 4), has_box,
        _vectors([b.get("center") for b in given], 3),
        _vectors([b.get("size") for b in given], 3),
        _numbers([b.get("yaw", 0.0) for b in given]),
    )
    rgb, depth = [f.get("rgb") for f in frames], [f.get("depth") for f in frames]
    _require(set(map(type, rgb)) <= _TEXT_OR_NULL and set(map(type, depth)) <= _TEXT_OR_NULL)
    label = [d.get("label") for d in dets]
    camera = [f.get("camera") for f in frames]
    _require(set(map(type, label)) <= {str} and set(map(type, camera)) <= {str})
    return _Fields(
        head=head,
        t=_numbers([f.get("t") for f in frames]),
        camera=camera,
        position=_vectors([p.get("position") for p in poses], 3),
        orientation=_vectors([p.get("orientation") for p in poses], 4),
        rgb=rgb, depth=depth,
        detected=np.array([d is not None for d in lists], dtype=bool),
        counts=[len(d) if d is not None else 0 for d in lists],
        label=label,
        confidence=_numbers([d.get("confidence") for d in dets]),
        **boxes_at,
    )


def _all_dicts(values: list[Any]) -> bool:
    return set(map(type, values)) <= {dict}


def _numbers(values: list[Any]) -> FloatArray:
    """Exact ints and floats (no bool, no numeric string, no null) as float64."""
    _require(set(map(type, values)) <= _NUMBER)
    try:
        return np.array(values, dtype=np.float64)
    except OverflowError as exc:
        raise _Unsure from exc


def _vectors(values: list[Any], width: int) -> FloatArray:
    """Lists of exactly ``width`` numbers as an (n, width) array."""
    _require(set(map(type, values)) <= {list})
    _require(set(map(len, values)) <= {width})
    return _numbers(list(chain.from_iterable(values))).reshape(-1, width)


def _checked(f: _Fields) -> ManifestColumns:
    """The columns, once every value is one the models accept."""
    names, cameras = cameras_of(f.head)
    frame_camera, unknown = _camera_index(_texts(f.camera, 64), names)
    given = (f.t, f.position, f.orientation, f.confidence, f.bbox[f.has_bbox],
             f.center[f.has_box], f.size[f.has_box], f.yaw[f.has_box])
    _require(all(np.isfinite(a).all() for a in given))
    _require((f.t >= 0).all())
    _require(_unit(f.orientation))
    _require(((f.confidence >= 0.0) & (f.confidence <= 1.0)).all())
    _require((f.has_bbox | f.has_box).all())
    u0, v0, u1, v1 = f.bbox[f.has_bbox].T
    _require(((u0 <= u1) & (v0 <= v1)).all())
    _require((f.size[f.has_box] > 0).all())
    raw_labels, labels = _labels(f.label)
    arrays = SessionArrays(
        camera_names=names,
        cameras=cameras,
        frame_t=f.t,
        frame_camera=frame_camera,
        frame_position=f.position,
        frame_orientation=f.orientation,
        frame_rgb=_optional_texts(f.rgb, 512),
        frame_depth=_optional_texts(f.depth, 512),
        frame_detected=f.detected,
        det_frame=np.repeat(np.arange(len(f.counts), dtype=np.int64), f.counts),
        det_label=labels,
        det_raw_label=raw_labels,
        det_confidence=f.confidence,
        det_bbox=f.bbox,
        det_center=f.center,
        det_size=f.size,
        det_yaw=f.yaw,
    )
    return ManifestColumns(ManifestHeader.of(f.head), arrays, unknown)


def _unit(q: FloatArray) -> bool:
    """Unit quaternions, by the models' sum of squares in their order (same rounding);
    norms this close to the tolerance are left to the models."""
    with np.errstate(over="ignore"):  # a norm beyond a double is inf, and refused
        norm = np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2])
                       + q[:, 3] * q[:, 3])
    return bool((np.abs(norm - 1.0) < QUATERNION_TOLERANCE - _QUATERNION_MARGIN).all())


def _texts(values: list[str], max_length: int) -> list[str]:
    """Strings of 1 to ``max_length`` characters (not stripped: the models do not)."""
    lengths = set(map(len, values))
    _require(not lengths or (min(lengths) >= 1 and max(lengths) <= max_length))
    return values


def _optional_texts(values: list[str | None], max_length: int) -> tuple[str | None, ...]:
    """Strings of 1 to ``max_length`` characters or null (a missing key is null)."""
    _texts([v for v in values if v is not None], max_length)
    return tuple(values)


def _camera_index(cameras: list[str], names: tuple[str, ...]) -> tuple[IntArray, dict[int, str]]:
    """Each frame's camera as an index into ``names``, -1 (and named) when not there."""
    index = {name: i for i, name in enumerate(names)}
    out = np.array([index.get(c, -1) for c in cameras], dtype=np.int64)
    unknown = {int(i): cameras[i] for i in np.flatnonzero(out < 0)}
    return out, unknown


def _plain(char: str) -> bool:
    """Printable ASCII other than space: whitespace to no definition of it."""
    return "!" <= char <= "~"


def _labels(values: list[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Labels stripped as the models strip them (1 to 64 characters), and normalised.

    pydantic strips Unicode whitespace, Python's ``str.strip`` a slightly different set
    (``\\x1c``, say); only ASCII whitespace is stripped here, and a label that would
    still begin or end with anything but printable ASCII is left to the models. Labels
    repeat (a few dozen classes), so each distinct one is looked at once.
    """
    stripped: dict[str, str] = {}
    for label in set(values):
        s = label.strip(_ASCII_SPACE)
        _require(1 <= len(s) <= 64 and _plain(s[0]) and _plain(s[-1]))
        stripped[label] = s
    raw = values if all(k == v for k, v in stripped.items()) else [stripped[v] for v in values]
    canonical = {s: normalise_label(s) for s in stripped.values()}
    return tuple(raw), tuple(canonical[s] for s in raw)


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

