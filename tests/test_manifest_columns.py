"""The columnar fast path of an upload (app.manifest_columns) against the careful path.

For every manifest, valid or mutated, the fast path either builds exactly the columns that
pydantic + ``model_columns`` build, or defers (None); it never accepts what the models
refuse. The column checks (consistency, capabilities) say what the per-frame checks on the
models said, word for word; and ``parse_manifest``'s answer to a bad upload is the careful
path's problem document.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator
from dataclasses import fields
from typing import Any

import numpy as np
import orjson
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from app import manifest_columns
from app.errors import Problem
from app.manifest import ManifestIssue, SessionManifest
from app.manifest_columns import (
    ManifestColumns,
    capability_issues,
    columns_of,
    consistency_issues,
    fast_columns,
    model_columns,
)
from app.services import ingest
from app.simulator import demo_scenario
from app.simulator.scale import synthetic_session

Doc = dict[str, Any]
PROPERTY = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------ helpers


def assert_same_arrays(fast: ManifestColumns, careful: ManifestColumns) -> None:
    """Same header, same unknown cameras, and every column equal: same dtype and shape,
    NaN where the other has NaN, same tuples with the same element types."""
    assert fast.header == careful.header
    assert dict(fast.unknown_cameras) == dict(careful.unknown_cameras)
    for f in fields(fast.arrays):
        a, b = getattr(fast.arrays, f.name), getattr(careful.arrays, f.name)
        if b is None:  # columns only the worker fills (det_partial, det_lifted)
            assert a is None, f.name
        elif isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray), f.name
            assert (a.dtype, a.shape) == (b.dtype, b.shape), f.name
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f.name
        else:
            assert type(a) is type(b) is tuple, f.name
            assert a == b, f.name
            assert [type(x) for x in a] == [type(x) for x in b], f.name


def careful_columns(data: Any) -> ManifestColumns | None:
    """The careful path's columns of parsed JSON, or None when pydantic refuses it."""
    try:
        return model_columns(SessionManifest.model_validate(data))
    except ValidationError:
        return None


def _dumps(doc: Doc) -> bytes | None:
    """JSON bytes, or None for what JSON cannot hold (an integer beyond 64 bits)."""
    try:
        return orjson.dumps(doc)
    except orjson.JSONEncodeError:
        return None


def check_equivalent(data: Any) -> ManifestColumns | None:
    """The fast path's columns of ``data`` (None: it deferred), after checking them
    against the careful path's: both its routes, from the parsed dicts (``columns_of``)
    and from the JSON bytes (``fast_columns``: msgspec's typed decode first)."""
    fast = columns_of(copy.deepcopy(data))
    careful = careful_columns(data)
    if careful is None:
        assert fast is None, "the fast path accepted what pydantic refuses"
    if fast is not None:
        assert careful is not None
        assert_same_arrays(fast, careful)
    raw = _dumps(data)
    if raw is not None:
        from_bytes = fast_columns(raw)
        careful = careful_columns(orjson.loads(raw))  # what JSON holds (NaN is null)
        if careful is None:
            assert from_bytes is None, "the typed decode accepted what pydantic refuses"
        if from_bytes is not None:
            assert careful is not None
            assert_same_arrays(from_bytes, careful)
    return fast


def simulated(seed: int, objects: int = 6, frames: int = 8) -> Doc:
    return synthetic_session(objects, frames, np.random.default_rng(seed))


def answer(call: Callable[[], Any]) -> Any:
    """A problem's document, or the value."""
    try:
        return call()
    except Problem as problem:
        return problem.document()


def assert_answered_as_the_careful_path(raw: bytes) -> None:
    """``parse_manifest`` answers ``raw`` as the careful path does: the same problem
    document, or the same columns."""
    fast = answer(lambda: ingest.parse_manifest(raw))
    careful = answer(lambda: ingest._parse_carefully(raw))
    if isinstance(careful, dict):
        assert fast == careful
        assert careful["status"] in (400, 422)
    else:
        assert isinstance(fast, ManifestColumns)
        assert_same_arrays(fast, careful)


def detections(doc: Doc) -> Iterator[Doc]:
    for frame in doc["frames"]:
        yield from frame.get("detections") or ()


# ------------------------------------------------------------------ valid manifests


@pytest.fixture(scope="module")
def demo_manifests() -> list[Doc]:
    return demo_scenario().manifests


def test_simulated_manifests_take_the_fast_path_with_the_careful_columns(
    demo_manifests: list[Doc],
) -> None:
    docs = [*demo_manifests, *(simulated(seed, 40, 60) for seed in range(5))]
    for doc in docs:
        raw = orjson.dumps(doc)
        fast = fast_columns(raw)
        assert fast is not None
        careful = careful_columns(orjson.loads(raw))
        assert careful is not None
        assert_same_arrays(fast, careful)
        assert fast.arrays.n_detections == sum(1 for _ in detections(doc))
        assert consistency_issues(fast) == []


def _ints_for_floats(doc: Doc) -> None:
    doc["frames"][0]["t"] = 0
    doc["frames"][0]["pose"] = {"position": [1, 2, 1], "orientation": [0, 0, 0, 1]}
    det = doc["frames"][1]["detections"][0]
    det["confidence"] = 1
    det["bbox"] = [10, 20, 30, 40]
    det["box3d"] = {"center": [1, 2, 0], "size": [1, 1, 2], "yaw": 0}


def _extra_keys(doc: Doc) -> None:
    doc["note"] = {"any": [1, "json"]}
    doc["frames"][0]["exposure"] = 0.01
    doc["frames"][0]["pose"]["frame_id"] = "map"
    doc["frames"][1]["detections"][0]["track"] = 7
    doc["frames"][1]["detections"][0]["box3d"]["score"] = None


def _null_and_missing_detections(doc: Doc) -> None:
    doc["frames"][0]["detections"] = None
    del doc["frames"][2]["detections"]
    doc["frames"][3]["detections"] = []


def _ascii_whitespace_labels(doc: Doc) -> None:
    dets = list(detections(doc))
    dets[0]["label"] = "  Cup\t"
    dets[1]["label"] = "\n\x0bdining_table\r\x0c "
    dets[2]["label"] = "x" * 64 + "   "


def _optional_fields(doc: Doc) -> None:
    frame = doc["frames"][1]
    frame["rgb"], frame["depth"] = "rgb/1.png", "d" * 512
    doc["frames"][2]["rgb"] = None
    dets = list(detections(doc))
    del dets[0]["box3d"]["yaw"]
    del dets[1]["bbox"]
    dets[2]["bbox"] = None
    dets[3]["box3d"] = None  # 2D only: valid, refused later as a capability


VALID_VARIATIONS = [_ints_for_floats, _extra_keys, _null_and_missing_detections,
                    _ascii_whitespace_labels, _optional_fields]


@pytest.mark.parametrize("vary", VALID_VARIATIONS, ids=[v.__name__ for v in VALID_VARIATIONS])
def test_valid_variations_take_the_fast_path(vary: Callable[[Doc], None]) -> None:
    doc = simulated(3)
    vary(doc)
    assert careful_columns(doc) is not None
    assert check_equivalent(doc) is not None
    assert fast_columns(orjson.dumps(doc)) is not None


def test_stripped_and_normalised_labels_and_default_yaw() -> None:
    doc = simulated(4)
    dets = list(detections(doc))
    dets[0]["label"] = " Dining_Table "
    del dets[0]["box3d"]["yaw"]
    fast = check_equivalent(doc)
    assert fast is not None
    assert fast.arrays.det_raw_label[0] == "Dining_Table"
    assert fast.arrays.det_label[0] == "dining table"
    assert fast.arrays.det_yaw[0] == 0.0


def test_empty_session_takes_the_fast_path() -> None:
    doc = simulated(5)
    doc["frames"] = []
    fast = check_equivalent(doc)
    assert fast is not None and fast.arrays.n_frames == 0 == fast.arrays.n_detections


def test_contract_fields_are_decoded_typed_and_extra_fields_through_the_dicts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """msgspec decodes a manifest of the contract's fields straight into typed frames; a
    field it does not know sends the manifest through orjson's dicts, still fast."""
    routes: list[str] = []
    through_dicts = manifest_columns.columns_of
    monkeypatch.setattr(manifest_columns, "columns_of",
                        lambda data: routes.append("dicts") or through_dicts(data))
    doc = simulated(9)
    assert fast_columns(orjson.dumps(doc)) is not None
    assert routes == []
    _extra_keys(doc)
    assert fast_columns(orjson.dumps(doc)) is not None
    assert routes == ["dicts"]


RAW_EDITS = {
    "number beyond a double in an extra field": (b'"t":0.0,', b'"t":0.0,"x":1e999,'),
    "number beyond a double in a typed field": (b'"t":0.0,', b'"t":1e999,'),
    "invalid UTF-8 in an extra field": (b'"t":0.0,', b'"t":0.0,"x":"\xff",'),
    "encoded surrogate in a label": (b'"label":"', b'"label":"\xed\xa0\x80'),
    "escaped lone surrogate in the name": (b'"name":"', b'"name":"\\ud800'),
    "integer beyond 64 bits as a position": (b'"position":[0.0', b'"position":[' + b"9" * 30),
    "integer as a time": (b'"t":0.0,', b'"t":0,'),
    "duplicate key, the last one wins": (b'"t":0.0,', b'"t":99.5,"t":0.0,'),
    "null where a frame's detections go": (b'"detections":[', b'"detections":null,"d":['),
}


@pytest.mark.parametrize("edit", RAW_EDITS.values(), ids=list(RAW_EDITS))
def test_bytes_the_typed_decode_meets_are_answered_as_the_careful_path(
    edit: tuple[bytes, bytes],
) -> None:
    old, new = edit
    original = orjson.dumps(simulated(10))
    assert old in original
    assert_answered_as_the_careful_path(original.replace(old, new, 1))


_HEAD = (b'{"format":"objmap.session/1","started_at":"2026-01-01T00:00:00Z",'
         b'"ended_at":"2026-01-01T00:00:01Z","cameras":{"c":{"width":640,"height":480,'
         b'"fx":500,"fy":500,"cx":320,"cy":240%s}},')
_FRAME = (b'"frames":[{"t":0,"camera":"c","pose":{"position":[0,0,0],'
          b'"orientation":[0,0,0,1]},"detections":[{"label":"cup","confidence":%s,'
          b'"bbox":[0,0,1,1]}]}]}')
_TIE = b"1.00000000000000011102230246251565404236316680908203125" + b"0" * 715
"""1 + 2**-53, exactly half way between 1.0 and the next double, in 769 digits: orjson
rounds it up, msgspec (rightly) to even."""
HOSTILE_BODIES = {
    "confidence an exact tie written in 769 digits": _HEAD % b"" + _FRAME % _TIE,
    "a time an exact tie written in 769 digits": (_HEAD % b"" + _FRAME % b"0.5").replace(
        b'"t":0', b'"t":' + _TIE),
    "a camera's extra field nested 1000 deep": (
        _HEAD % (b',"x":' + b"[" * 1000 + b"]" * 1000) + _FRAME % b"0.5"),
    "cloud nested 1000 deep": b'{"cloud":' + b"[" * 1000 + b"]" * 1000 + b',"frames":[]}',
}


@pytest.mark.parametrize("raw", HOSTILE_BODIES.values(), ids=list(HOSTILE_BODIES))
def test_hostile_bodies_are_answered_as_the_careful_path(raw: bytes) -> None:
    """Found by a review of the typed decode: numbers long enough for orjson and msgspec
    to round apart, and nesting deeper than msgspec's recursion but within orjson's."""
    assert_answered_as_the_careful_path(raw)


# ------------------------------------------------------------------ mutations

WEIRD_VALUES = [
    True, False, None, 0, 1, -1, 2, 0.5, -0.0, 1.5, 1e308, -1e308, 2**53 + 1, 2**63,
    2**64 - 1, math.nan, math.inf, -math.inf, "1.5", "0", "", " ", "cup", "NaN",
    [], [0], [1, 2, 3], [0, 0, 0, 1], [1, 2, 3, 4], [True, 0, 0, 1], ["1", 2, 3], {},
    {"center": [0, 0, 0], "size": [1, 1, 1]}, {"center": [0, 0, 0], "size": [1, 1, 0]},
    "  cup  ", "\tcup\n", "\xa0cup", "cup\x85", "\x1ccup", "cup\u3000", "\u200bcup", "cup\x00",
    " " * 5, "a" * 64, "a" * 65, " " + "b" * 64, "x" * 512, "x" * 513,
]
KEYS = ["t", "camera", "pose", "position", "orientation", "detections", "rgb", "depth",
        "label", "confidence", "bbox", "box3d", "center", "size", "yaw", "extra"]


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


@st.composite
def mutated(draw: st.DrawFn) -> Doc:
    """A simulated manifest with one to three things changed somewhere in it: a value
    replaced (wrong type, bool, numeric string, NaN, whitespace), scaled, or removed, or
    a key added."""
    doc = simulated(draw(st.integers(0, 2**16)), draw(st.integers(1, 6)),
                    draw(st.integers(1, 6)))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        path = draw(st.sampled_from(paths))
        parent: Any = doc
        for key in path[:-1]:
            parent = parent[key]
        last = path[-1]
        op = draw(st.sampled_from(["replace", "replace", "delete", "add", "scale"]))
        if op == "delete" and isinstance(parent, dict):
            del parent[last]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(KEYS))] = copy.deepcopy(
                draw(st.sampled_from(WEIRD_VALUES)))
        elif op == "scale" and type(parent[last]) in (int, float):
            parent[last] = parent[last] * draw(st.sampled_from([-1, 0, 2, 1.0005, 0.999, 1e300]))
        else:
            parent[last] = copy.deepcopy(draw(st.sampled_from(WEIRD_VALUES)))
    return doc


@PROPERTY
@given(mutated())
def test_mutated_manifest_fast_path_is_the_careful_path_or_defers(doc: Doc) -> None:
    check_equivalent(doc)


@PROPERTY
@given(mutated())
def test_parse_answers_a_bad_upload_as_the_careful_path(doc: Doc) -> None:
    raw = _dumps(doc)
    assume(raw is not None)
    assert raw is not None
    assert_answered_as_the_careful_path(raw)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, True, "0.5", None])
@pytest.mark.parametrize("where", [
    lambda d: d["frames"][1], lambda d: d["frames"][1]["pose"]["orientation"],
    lambda d: d["frames"][1]["detections"][0], lambda d: d["frames"][1]["detections"][0]["bbox"],
    lambda d: d["frames"][1]["detections"][0]["box3d"]["size"],
    lambda d: d["frames"][1]["detections"][0]["box3d"],
], ids=["t", "orientation", "confidence", "bbox", "size", "yaw"])
def test_non_numbers_and_lax_numbers_are_left_to_the_careful_path(where: Callable[[Doc], Any],
                                                  value: Any) -> None:
    doc = simulated(6)
    target = where(doc)
    key = {list: 0}.get(type(target))
    if key is None:
        key = next(k for k in ("t", "confidence", "yaw") if k in target)
    target[key] = value
    assert columns_of(doc) is None
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        assert careful_columns(doc) is None
    else:  # pydantic's lax mode takes a bool or a numeric string as a float
        check_equivalent(doc)


@pytest.mark.parametrize("label", ["\xa0cup", "cup\x85", "\x1ccup", "cup\u3000", "\u200bcup"])
def test_unicode_edged_labels_are_left_to_the_careful_path(label: str) -> None:
    """pydantic and Python strip different sets of Unicode whitespace."""
    doc = simulated(7)
    next(detections(doc))["label"] = label
    assert columns_of(doc) is None
    assert careful_columns(doc) is not None


def test_quaternion_on_the_tolerance_is_left_to_the_careful_path() -> None:
    doc = simulated(8)
    doc["frames"][0]["pose"]["orientation"] = [0.0, 0.0, 0.0, 1.001]
    assert columns_of(doc) is None
    doc["frames"][0]["pose"]["orientation"] = [0.0, 0.0, 0.0, 1.0009]
    assert check_equivalent(doc) is not None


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
        if frame.detections is None and frame.rgb is not None and not detector:
            out.append(ManifestIssue(
                f"frames[{i}].detections", "no_detector",
                "this frame asks for server-side detection, but no detector is "
                "configured (OBJMAP_DETECTOR_MODEL)"))
        elif frame.detections is None and frame.rgb is not None and files is None:
            out.append(ManifestIssue(f"frames[{i}].rgb", "file_required",
                                     "server-side detection needs the rgb image: send the "
                                     "session as a bundle"))
        for j, det in enumerate(frame.detections or ()):
            where = f"frames[{i}].detections[{j}].box3d"
            if det.box3d is None and frame.depth is None:
                out.append(ManifestIssue(where, "depth_required", "a 2D-only detection "
                                         "needs the frame's depth image"))
            elif det.box3d is None and files is None:
                out.append(ManifestIssue(where, "file_required", "a 2D-only detection is "
                                         "lifted with the depth image: send a bundle"))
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
    fast = check_equivalent(doc)
    if fast is not None:
        assert consistency_issues(fast) == consistency_issues(careful)
        assert capability_issues(fast, files, detector) == capability_issues(
            careful, files, detector)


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
