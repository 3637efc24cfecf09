"""The checks on a manifest's columns (app.manifest_columns) say what the per-frame checks
on the models said, word for word: same locations, messages, order and cut-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.manifest import ManifestIssue, SessionManifest
from app.manifest_columns import capability_issues, consistency_issues, model_columns
from app.simulator.scale import synthetic_session

Doc = dict[str, Any]
PROPERTY = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def simulated(seed: int, objects: int = 6, frames: int = 8) -> Doc:
    return synthetic_session(objects, frames, np.random.default_rng(seed))


# ------------------------------------------------------------------ the column checks


def reference_consistency(m: SessionManifest) -> list[ManifestIssue]:
    """The cross-field checks as they were on the models, frame by frame."""
    issues: list[ManifestIssue] = []
    if m.ended_at < m.started_at:
        issues.append(ManifestIssue("ended_at", "time_order", "ended_at is before started_at"))
    previous = 0.0
    duration = (m.ended_at - m.started_at).total_seconds()
    for i, frame in enumerate(m.frames):
        if frame.t < previous:
            issues.append(ManifestIssue(f"frames[{i}].t", "time_order",
                                        f"time goes backwards: t = {frame.t} after {previous}"))
        elif frame.t > duration + 1.0:
            issues.append(ManifestIssue(
                f"frames[{i}].t", "time_order",
                f"t = {frame.t} s is after ended_at ({duration:.1f} s after started_at)"))
        previous = max(previous, frame.t)
        camera = m.cameras.get(frame.camera)
        if camera is None:
            issues.append(ManifestIssue(f"frames[{i}].camera", "unknown_camera",
                                        f"camera {frame.camera!r} is not in cameras"))
            continue
        for j, det in enumerate(frame.detections or ()):
            if det.bbox is None:
                continue
            u0, v0, u1, v1 = det.bbox
            if u0 < 0 or v0 < 0 or u1 > camera.width or v1 > camera.height:
                issues.append(ManifestIssue(
                    f"frames[{i}].detections[{j}].bbox", "bbox_outside_image",
                    f"bbox {det.bbox} is outside the {camera.width}x{camera.height} image"))
        if len(issues) >= 20:
            break
    return issues


def reference_capabilities(m: SessionManifest, files: set[str] | None,
                           detector: bool) -> list[ManifestIssue]:
    """The capability checks as they were on the models, frame by frame."""
    out: list[ManifestIssue] = []
    for i, frame in enumerate(m.frames):
        for name, path in (("rgb", frame.rgb), ("depth", frame.depth)):
            if path is not None and files is not None and path not in files:
                out.append(ManifestIssue(f"frames[{i}].{name}", "missing_file",
                                         f"file {path!r} is not in the bundle"))
        if frame.detections is None and frame.rgb is not None:
            if not detector:
                out.append(ManifestIssue(
                    f"frames[{i}].detections", "no_detector",
                    "this frame asks for server-side detection, but no detector is "
                    "configured (OBJMAP_DETECTOR_MODEL)"))
            else:
                out.append(ManifestIssue(f"frames[{i}].detections", "unsupported",
                                         "server-side detection is not available in this "
                                         "version"))
        for j, det in enumerate(frame.detections or ()):
            if det.box3d is None:
                where = f"frames[{i}].detections[{j}].box3d"
                if frame.depth is None:
                    out.append(ManifestIssue(where, "depth_required", "a 2D-only detection "
                                             "needs the frame's depth image"))
                else:
                    out.append(ManifestIssue(where, "unsupported", "lifting 2D boxes with "
                                             "depth is not available in this version; send "
                                             "box3d"))
        if len(out) >= 20:
            break
    if m.cloud is not None and files is not None and m.cloud not in files:
        out.append(ManifestIssue("cloud", "missing_file", f"file {m.cloud!r} is not in the bundle"))
    return out


@st.composite
def inconsistent(draw: st.DrawFn) -> Doc:
    """A valid-typed manifest with times, cameras, 2D boxes, files and detections changed:
    anything from one issue to dozens (past the 20 after which the checks stop)."""
    doc = simulated(draw(st.integers(0, 2**16)), draw(st.integers(1, 8)),
                    draw(st.integers(1, 40)))
    doc["cameras"]["side"] = {**doc["cameras"]["head"], "width": 320, "height": 240}
    if draw(st.booleans()):
        doc["cloud"] = draw(st.sampled_from(["cloud.ply", "other.ply"]))
    frames = doc["frames"]
    for _ in range(draw(st.integers(0, 60))):
        frame = frames[draw(st.integers(0, len(frames) - 1))]
        change = draw(st.sampled_from(["t", "camera", "bbox", "ended", "rgb", "depth",
                                       "server", "flat"]))
        dets = frame.get("detections") or []
        if change == "t":
            frame["t"] = draw(st.sampled_from([0.0, 0.25, 1.0, 2, 1e4, -0.0]))
        elif change == "camera":
            frame["camera"] = draw(st.sampled_from(["head", "side", "tail", "Head"]))
        elif change == "bbox" and dets:
            dets[draw(st.integers(0, len(dets) - 1))]["bbox"] = draw(st.sampled_from([
                [600, 100, 700, 200], [-5, 1, 3, 4], [0, 0, 640, 480], [10, 400, 40, 481],
                [300, 200, 321, 241], [0, 0, 320, 240], [1.5, 2.5, 3.5, 4.5]]))
        elif change == "ended":
            doc["ended_at"] = draw(st.sampled_from([
                "2026-11-02T07:00:00Z", "2026-11-02T08:00:00Z", "2026-11-02T08:00:02Z"]))
        elif change in ("rgb", "depth"):
            frame[change] = draw(st.sampled_from([None, "rgb/a.png", "depth/a.png", "x.png"]))
        elif change == "server":
            frame.pop("detections", None)
            frame["rgb"] = "rgb/a.png"
        elif change == "flat" and dets:
            dets[draw(st.integers(0, len(dets) - 1))]["box3d"] = None
    return doc


@PROPERTY
@given(inconsistent(), st.sampled_from([None, set(), {"rgb/a.png", "cloud.ply"},
                                        {"rgb/a.png", "depth/a.png", "x.png", "cloud.ply"}]),
       st.booleans())
def test_column_checks_say_what_the_model_checks_said(doc: Doc, files: set[str] | None,
                                                      detector: bool) -> None:
    model = SessionManifest.model_validate(doc)
    careful = model_columns(model)
    assert consistency_issues(careful) == reference_consistency(model)
    assert capability_issues(careful, files, detector) == reference_capabilities(
        model, files, detector)


def test_issues_stop_after_the_frame_that_reaches_twenty() -> None:
    doc = simulated(9, 4, 60)
    for frame in doc["frames"][5:]:
        frame["t"] = 0.0
    model = SessionManifest.model_validate(doc)
    issues = consistency_issues(model_columns(model))
    assert issues == reference_consistency(model)
    assert [i.location for i in issues] == [f"frames[{i}].t" for i in range(5, 25)]


def test_unknown_cameras_do_not_stop_the_checks() -> None:
    """As on the models: a frame with an unknown camera skips the stop test."""
    doc = simulated(10, 4, 60)
    for frame in doc["frames"][5:]:
        frame["camera"] = "tail"
    model = SessionManifest.model_validate(doc)
    issues = consistency_issues(model_columns(model))
    assert issues == reference_consistency(model)
    assert len(issues) == 55
    assert issues[0] == ManifestIssue("frames[5].camera", "unknown_camera",
                                      "camera 'tail' is not in cameras")
