"""A session manifest as columns, and the checks that run on the columns.

The cross-field checks (time order, known cameras, 2D boxes inside their image) and the
capability checks (files in the bundle, server-side detection, 2D-only detections) look at
whole columns at once (numpy) rather than at one model per frame and detection, and name
the same fields with the same messages as those per-frame checks did. Every way of
building the columns of an upload shares them.
"""

from __future__ import annotations

from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from numpy.typing import NDArray

from app.manifest import ManifestIssue, SessionManifest
from app.session_arrays import IntArray, SessionArrays, from_manifest

MAX_ISSUES = 20
"""After the frame that brings the issues to this many, the checks stop (as they did per
frame on the models): an answer names the first problems, not ten thousand of them."""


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


def model_columns(manifest: SessionManifest) -> ManifestColumns:
    """The columns of a manifest that pydantic validated."""
    unknown = {i: f.camera for i, f in enumerate(manifest.frames)
               if f.camera not in manifest.cameras}
    return ManifestColumns(ManifestHeader.of(manifest), from_manifest(manifest), unknown)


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
    bare JSON manifest), frames asking for server-side detection, 2D-only detections."""
    a = columns.arrays
    n = a.n_frames
    has_rgb = np.array([p is not None for p in a.frame_rgb], dtype=bool)
    missing_rgb = _missing(a.frame_rgb, files)
    missing_depth = _missing(a.frame_depth, files)
    asks = ~a.frame_detected & has_rgb
    flat = np.isnan(a.det_center[:, 0])  # no box3d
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
        if asks[i]:
            out.append(_server_detection(i, detector_configured))
        for j, _ in dets:
            where = f"frames[{i}].detections[{j}].box3d"
            if a.frame_depth[i] is None:
                out.append(ManifestIssue(where, "depth_required",
                                         "a 2D-only detection needs the frame's depth image"))
            else:
                out.append(ManifestIssue(where, "unsupported", "lifting 2D boxes with depth is "
                                         "not available in this version; send box3d"))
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


def _server_detection(i: int, detector_configured: bool) -> ManifestIssue:
    if not detector_configured:
        return ManifestIssue(
            f"frames[{i}].detections", "no_detector",
            "this frame asks for server-side detection, but no detector is configured "
            "(OBJMAP_DETECTOR_MODEL)",
        )
    return ManifestIssue(f"frames[{i}].detections", "unsupported",
                         "server-side detection is not available in this version")
