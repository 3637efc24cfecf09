"""Bad uploads: each gets a 4xx RFC 9457 problem naming the field, and stores nothing.

Also the good cases the bad ones are measured against (a valid JSON manifest, zip and tar
bundles) and upload idempotency (same body, ``Idempotency-Key``).
"""

from __future__ import annotations

import copy
import io
import json
import tarfile
import uuid
import zipfile
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import func, select

from app.blobs import BlobStore
from app.db import files as session_files
from app.db.database import Database
from app.db.files import StoredFile
from app.db.models import Job, SessionFile, SessionRecord
from tests.conftest import ADMIN_HEADERS, migrated_database, serve, wait_for_job
from tests.factories import CAMERA, manifest

SENTINEL = 12345.678
Doc = dict[str, Any]


def base() -> Doc:
    return manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8])])


def raw(doc: Doc) -> bytes:
    return json.dumps(doc).encode()


# ---------------------------------------------------------------- helpers
#
# One server per backend for the module (a PostgreSQL database per test would dominate the
# run time); every test gets a site of its own and checks that site's sessions and jobs.


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
            postgres_available: bool) -> Iterator[str]:
    with migrated_database(request.param, tmp_path_factory.mktemp(request.param),
                           postgres_available) as url:
        yield url


@pytest.fixture(scope="module")
def server(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with serve(tmp_path_factory.mktemp("server"), backend) as client:
        yield client


def files_under(path: Path) -> set[Path]:
    return set(path.rglob("*")) if path.exists() else set()


@dataclass
class Home:
    """A fresh site on a server, and what the server's folders held before the test."""

    client: TestClient
    slug: str
    bundles_before: set[Path] = field(default_factory=set)

    @classmethod
    def create(cls, client: TestClient) -> Home:
        slug = f"home-{uuid.uuid4().hex[:12]}"
        r = client.put(f"/api/v1/sites/{slug}", json={"name": "Home"}, headers=ADMIN_HEADERS)
        assert r.status_code == 201, r.text
        return cls(client, slug, files_under(cls._settings(client).bundle_dir))

    @staticmethod
    def _settings(client: TestClient) -> Any:
        return client.app.state.settings  # type: ignore[attr-defined]

    @property
    def sessions(self) -> str:
        return f"/api/v1/sites/{self.slug}/sessions"

    def post(self, body: bytes, content_type: str | None = "application/json",
             **headers: str) -> Any:
        sent = {**ADMIN_HEADERS, **headers}
        if content_type is not None:
            sent["Content-Type"] = content_type
        return self.client.post(self.sessions, content=body, headers=sent)

    def post_doc(self, doc: Doc, **headers: str) -> Any:
        return self.client.post(self.sessions, json=doc, headers={**ADMIN_HEADERS, **headers})

    def _database(self) -> Database:
        database: Database = self.client.app.state.database  # type: ignore[attr-defined]
        return database

    def job_count(self) -> int:
        with self._database().reading() as db:
            return int(db.scalar(select(func.count()).select_from(Job)
                                 .where(Job.site_id == self.slug)) or 0)

    def stored_files(self, session_id: str) -> dict[str, StoredFile]:
        with self._database().reading() as db:
            return session_files.of_session(db, session_id)

    def assert_stored_nothing(self, sessions: int = 0) -> list[Doc]:
        """The site has ``sessions`` sessions and jobs; no upload or staging file is left
        over, and only those sessions have files."""
        r = self.client.get(self.sessions, headers=ADMIN_HEADERS)
        assert r.status_code == 200, r.text
        listed = r.json()
        assert len(listed) == sessions, listed
        assert self.job_count() == sessions
        settings = self._settings(self.client)
        assert files_under(settings.upload_dir) == set()
        assert files_under(settings.bundle_dir) - self.bundles_before == set()
        with self._database().reading() as db:
            owners = set(db.scalars(
                select(SessionFile.session_id).join(
                    SessionRecord, SessionRecord.id == SessionFile.session_id)
                .where(SessionRecord.site_id == self.slug)))
        assert owners <= {s["id"] for s in listed}
        return listed


@pytest.fixture
def home(server: TestClient) -> Home:
    return Home.create(server)


def assert_problem(r: Any, status: int, location: str | None) -> Doc:
    """An RFC 9457 document with ``status``; ``location`` named in detail and errors."""
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    doc = r.json()
    for key in ("type", "title", "status", "detail"):
        assert key in doc, doc
    assert doc["status"] == status
    assert isinstance(doc["type"], str) and doc["type"]
    assert isinstance(doc["title"], str) and doc["title"]
    assert isinstance(doc["detail"], str) and doc["detail"]
    if location is not None:
        assert location in doc["detail"], doc
        errors = doc.get("errors")
        assert errors, doc
        for err in errors:
            assert set(err) >= {"location", "message", "type"}, err
        assert location in [e["location"] for e in errors], doc
    return doc


# ---------------------------------------------------------------- JSON manifests


def _set(path: str, value: Any) -> Callable[[Doc], None]:
    """Mutation setting ``frames.2.pose.position`` (dots, ints index lists) to ``value``."""

    def apply(doc: Doc) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        target: Any = doc
        for p in parents:
            target = target[p]
        target[last] = value

    return apply


def _delete(path: str) -> Callable[[Doc], None]:
    def apply(doc: Doc) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        target: Any = doc
        for p in parents:
            target = target[p]
        del target[last]

    return apply


def _scale_quaternion(frame: int, factor: float) -> Callable[[Doc], None]:
    def apply(doc: Doc) -> None:
        q = doc["frames"][frame]["pose"]["orientation"]
        doc["frames"][frame]["pose"]["orientation"] = [v * factor for v in q]

    return apply


def _ask_server_detection(doc: Doc) -> None:
    doc["frames"][2]["rgb"] = "rgb/000002.jpg"
    del doc["frames"][2]["detections"]


def _two_d_only(doc: Doc) -> None:
    doc["frames"][0]["detections"][0] = {"label": "cup", "confidence": 0.9,
                                         "bbox": [300, 200, 340, 260]}


def _bbox_outside(box: list[float]) -> Callable[[Doc], None]:
    def apply(doc: Doc) -> None:
        doc["frames"][1]["detections"][0]["bbox"] = box

    return apply


def _ended_before_started(doc: Doc) -> None:
    doc["ended_at"] = "2026-12-01T07:59:00Z"


INVALID_MANIFESTS = [
    # wrong types
    ("t-string", _set("frames.0.t", "zero"), "frames[0].t"),
    ("width-string", _set("cameras.head.width", "wide"), "cameras.head.width"),
    ("frames-object", _set("frames", {"0": {}}), "frames"),
    ("position-short", _set("frames.1.pose.position", [1.0, 2.0]), "frames[1].pose.position"),
    ("position-string", _set("frames.1.pose.position.2", "high"),
     "frames[1].pose.position[2]"),
    ("confidence-above-one", _set("frames.0.detections.0.confidence", 1.5),
     "frames[0].detections[0].confidence"),
    ("size-negative", _set("frames.5.detections.1.box3d.size.0", -0.1),
     "frames[5].detections[1].box3d.size[0]"),
    ("started-at-not-a-time", _set("started_at", "this morning"), "started_at"),
    ("started-at-naive", _set("started_at", "2026-12-01T08:00:00"), "started_at"),
    ("started-at-before-utc-year-1", _set("started_at", "0001-01-01T00:00:00+01:00"),
     "started_at"),
    ("ended-at-after-utc-year-9999", _set("ended_at", "9999-12-31T23:59:59-01:00"),
     "ended_at"),
    ("cameras-empty", _set("cameras", {}), "cameras"),
    # missing fields
    ("no-frames", _delete("frames"), "frames"),
    ("no-started-at", _delete("started_at"), "started_at"),
    ("no-ended-at", _delete("ended_at"), "ended_at"),
    ("no-format", _delete("format"), "format"),
    ("no-cameras", _delete("cameras"), "cameras"),
    ("frame-without-pose", _delete("frames.3.pose"), "frames[3].pose"),
    ("frame-without-camera", _delete("frames.3.camera"), "frames[3].camera"),
    ("detection-without-label", _delete("frames.0.detections.1.label"),
     "frames[0].detections[1].label"),
    ("detection-without-box", _delete("frames.4.detections.0.box3d"),
     "frames[4].detections[0]"),
    # geometry
    ("quaternion-norm-1.002", _scale_quaternion(3, 1.002), "frames[3].pose.orientation"),
    ("quaternion-norm-0.998", _scale_quaternion(3, 0.998), "frames[3].pose.orientation"),
    ("quaternion-zero", _set("frames.2.pose.orientation", [0.0, 0.0, 0.0, 0.0]),
     "frames[2].pose.orientation"),
    ("bbox-right-of-image", _bbox_outside([600, 100, 700, 200]), "frames[1].detections[0].bbox"),
    ("bbox-negative", _bbox_outside([-5, 100, 40, 200]), "frames[1].detections[0].bbox"),
    ("bbox-below-image", _bbox_outside([10, 400, 40, 481]), "frames[1].detections[0].bbox"),
    ("unknown-camera", _set("frames.4.camera", "tail"), "frames[4].camera"),
    # time
    ("t-backwards", _set("frames.3.t", 1.5), "frames[3].t"),
    ("t-negative", _set("frames.0.t", -1.0), "frames[0].t"),
    ("ended-before-started", _ended_before_started, "ended_at"),
    # NUL characters: SQLite would store them, PostgreSQL cannot; both refuse them
    ("nul-in-name", _set("name", "morning\u0000patrol"), "name"),
    ("nul-in-robot", _set("robot", "\u0000"), "robot"),
    ("nul-in-label", _set("frames.2.detections.1.label", "cu\u0000p"),
     "frames[2].detections[1].label"),
    ("nul-in-camera-name", _set("cameras.he\u0000ad", dict(CAMERA)), "cameras.he\u0000ad"),
    ("nul-in-extra-field", _set("frames.0.note", "\u0000"), "frames[0].note"),
    # format and capabilities
    ("wrong-format", _set("format", "objmap.session/2"), "format"),
    ("server-side-detection-without-detector", _ask_server_detection, "frames[2].detections"),
    ("2d-only-without-depth", _two_d_only, "frames[0].detections[0].box3d"),
]


@pytest.mark.parametrize(("mutate", "location"), [c[1:] for c in INVALID_MANIFESTS],
                         ids=[c[0] for c in INVALID_MANIFESTS])
def test_invalid_manifest_is_refused_naming_the_field(
    home: Home, mutate: Callable[[Doc], None], location: str,
) -> None:
    doc = base()
    mutate(doc)
    assert_problem(home.post_doc(doc), 422, location)
    home.assert_stored_nothing()


def _text_replace(old: str, new: str) -> bytes:
    doc = base()
    doc["frames"][2]["pose"]["position"][0] = SENTINEL
    text = json.dumps(doc)
    assert str(old) in text
    return text.replace(old, new, 1).encode()


def _extra(value: bytes) -> bytes:
    """The base manifest with an extra top-level field of raw JSON ``value``."""
    return raw(base())[:-1] + b', "extra": ' + value + b"}"


MALFORMED_BODIES = [
    ("truncated", b'{"format": "objmap.session/1", "frames": [', 400, "body"),
    ("trailing-garbage", raw(base()) + b"}", 400, "body"),
    ("not-utf8", b'{"format": "\xff"}', 400, "body"),
    ("nan-literal", _text_replace(str(SENTINEL), "NaN"), 400, "body"),
    ("infinity-literal", _text_replace(str(SENTINEL), "Infinity"), 400, "body"),
    ("minus-infinity-literal", _text_replace(str(SENTINEL), "-Infinity"), 400, "body"),
    # 1e999 is valid JSON syntax but overflows a double: the field is named
    ("overflow-1e999", _text_replace(str(SENTINEL), "1e999"), 422,
     "frames[2].pose.position[0]"),
    ("overflow-minus-1e999", _text_replace(str(SENTINEL), "-1e999"), 422,
     "frames[2].pose.position[0]"),
    ("huge-integer", _text_replace(str(SENTINEL), "1" + "0" * 400), 422,
     "frames[2].pose.position[0]"),
    ("nested-beyond-the-parser-limit", _extra(b"[" * 2000 + b"]" * 2000), 400, "body"),
    # deeper than Python's recursion limit, within the parser's: the NUL is still found
    ("nul-nested-deep", _extra(b"[" * 1020 + b'"\\u0000"' + b"]" * 1020), 422,
     "extra" + "[0]" * 1020),
    ("array-body", b"[1, 2, 3]", 422, "body"),
    ("string-body", b'"objmap.session/1"', 422, "body"),
    ("null-body", b"null", 422, "body"),
    ("empty-body", b"", 400, "body"),
]


@pytest.mark.parametrize(("body", "status", "location"), [c[1:] for c in MALFORMED_BODIES],
                         ids=[c[0] for c in MALFORMED_BODIES])
def test_malformed_json_is_refused(home: Home, body: bytes, status: int,
                                   location: str) -> None:
    assert_problem(home.post(body), status, location)
    home.assert_stored_nothing()


def test_quaternion_within_tolerance_is_accepted(home: Home) -> None:
    doc = base()
    _scale_quaternion(3, 1.0005)(doc)
    _scale_quaternion(4, 0.9995)(doc)
    r = home.post_doc(doc)
    assert r.status_code == 202, r.text
    assert wait_for_job(home.client, r.json()["job"]["id"])["status"] == "succeeded"
    home.assert_stored_nothing(sessions=1)


@pytest.mark.parametrize("content_type", ["text/plain", "application/xml",
                                          "multipart/form-data; boundary=x", ""])
def test_unsupported_content_type_is_415(home: Home, content_type: str) -> None:
    assert_problem(home.post(raw(base()), content_type or None), 415, "header.content-type")
    home.assert_stored_nothing()


# ---------------------------------------------------------------- bundles

def encoded(image: np.ndarray, fmt: str = "PNG") -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format=fmt)
    return buffer.getvalue()


H, W = CAMERA["height"], CAMERA["width"]
RGB = encoded(np.full((H, W, 3), 90, np.uint8))
DEPTH = encoded(np.full((H, W), 1500, np.uint16))
FILE = RGB


def with_files(doc: Doc) -> Doc:
    """The manifest naming an rgb and a depth image for every frame, and a cloud."""
    doc = copy.deepcopy(doc)
    for i, frame in enumerate(doc["frames"]):
        frame["rgb"] = f"rgb/{i:06d}.png"
        frame["depth"] = f"depth/{i:06d}.png"
    doc["cloud"] = "cloud.ply"
    return doc


def bundle_files(doc: Doc) -> dict[str, bytes]:
    files = {"manifest.json": raw(doc), "cloud.ply": b"ply\nformat ascii 1.0\nend_header\n"}
    for frame in doc["frames"]:
        files[frame["rgb"]] = RGB
        files[frame["depth"]] = DEPTH
    return files


def make_zip(files: dict[str, bytes], symlinks: dict[str, str] | None = None,
             compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in files.items():
            archive.writestr(zipfile.ZipInfo(name), data, compress_type=compression)
        for name, target in (symlinks or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = (0o120777 << 16)
            archive.writestr(info, target)
    return buffer.getvalue()


def make_tar(files: dict[str, bytes], mode: str = "w:gz",
             links: dict[str, tuple[bytes, str]] | None = None) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode=mode) as archive:  # type: ignore[call-overload]
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            archive.addfile(info, io.BytesIO(data))
        for name, (kind, target) in (links or {}).items():
            info = tarfile.TarInfo(name)
            info.type = kind
            info.linkname = target
            archive.addfile(info)
    return buffer.getvalue()


def _missing(name: str) -> bytes:
    files = bundle_files(with_files(base()))
    del files[name]
    return make_zip(files)


def _bundle_with_manifest(doc_bytes: bytes) -> bytes:
    files = bundle_files(with_files(base()))
    files["manifest.json"] = doc_bytes
    return make_zip(files)


def _bad_manifest_in_bundle() -> bytes:
    doc = with_files(base())
    _scale_quaternion(1, 1.01)(doc)
    files = bundle_files(doc)
    return make_tar(files)


GOOD_FILES = bundle_files(with_files(base()))

INVALID_BUNDLES = [
    ("zip-without-manifest",
     make_zip({k: v for k, v in GOOD_FILES.items() if k != "manifest.json"}),
     "application/zip", 422, "bundle"),
    ("manifest-not-at-root",
     make_zip({("session/" + k): v for k, v in GOOD_FILES.items()}),
     "application/zip", 422, "bundle"),
    ("tar-without-manifest",
     make_tar({k: v for k, v in GOOD_FILES.items() if k != "manifest.json"}),
     "application/gzip", 422, "bundle"),
    ("not-a-zip", b"PK\x03\x04 this is not really a zip archive", "application/zip", 422, "body"),
    ("not-a-tar", b"\x1f\x8b\x08 this is not really a gzip", "application/gzip", 422, "body"),
    ("zip-slip-dotdot", make_zip({**GOOD_FILES, "../evil.json": b"{}"}), "application/zip",
     422, "bundle['../evil.json']"),
    ("zip-slip-nested-dotdot", make_zip({**GOOD_FILES, "rgb/../../evil.json": b"{}"}),
     "application/zip", 422, "bundle['rgb/../../evil.json']"),
    ("zip-slip-absolute", make_zip({**GOOD_FILES, "/tmp/evil.json": b"{}"}), "application/zip",
     422, "bundle['/tmp/evil.json']"),
    ("zip-slip-backslash", make_zip({**GOOD_FILES, "..\\evil.json": b"{}"}), "application/zip",
     422, "bundle['..\\\\evil.json']"),
    ("zip-symlink", make_zip(GOOD_FILES, symlinks={"link": "/etc/passwd"}), "application/zip",
     422, "bundle['link']"),
    ("tar-slip-dotdot", make_tar({**GOOD_FILES, "../evil.json": b"{}"}), "application/gzip",
     422, "bundle['../evil.json']"),
    ("tar-slip-absolute", make_tar({**GOOD_FILES, "/tmp/evil.json": b"{}"}), "application/x-tar",
     422, "bundle['/tmp/evil.json']"),
    ("tar-symlink", make_tar(GOOD_FILES, links={"link": (tarfile.SYMTYPE, "/etc/passwd")}),
     "application/gzip", 422, "bundle['link']"),
    ("tar-symlink-as-image",
     make_tar({k: v for k, v in GOOD_FILES.items() if k != "rgb/000000.png"},
              links={"rgb/000000.png": (tarfile.SYMTYPE, "../../../etc/passwd")}),
     "application/gzip", 422, "bundle['rgb/000000.png']"),
    ("tar-hardlink", make_tar(GOOD_FILES, links={"hard": (tarfile.LNKTYPE, "manifest.json")}),
     "application/x-tar", 422, "bundle['hard']"),
    ("tar-fifo", make_tar(GOOD_FILES, links={"fifo": (tarfile.FIFOTYPE, "")}),
     "application/gzip", 422, "bundle['fifo']"),
    ("names-missing-rgb", _missing("rgb/000003.png"), "application/zip", 422, "frames[3].rgb"),
    ("names-missing-depth", _missing("depth/000000.png"), "application/zip", 422,
     "frames[0].depth"),
    ("names-missing-cloud", _missing("cloud.ply"), "application/zip", 422, "cloud"),
    ("manifest-invalid-in-bundle", _bad_manifest_in_bundle(), "application/gzip", 422,
     "frames[1].pose.orientation"),
    ("manifest-malformed-in-bundle", _bundle_with_manifest(b'{"format": '), "application/zip",
     400, None),
    ("file-and-folder", make_zip({**GOOD_FILES, "extra": b"x", "extra/inner": b"y"}),
     "application/zip", 422, "bundle['extra/inner']"),
    ("same-path-twice", make_tar({**GOOD_FILES, "extra/a": b"x", "extra/./a": b"y"}),
     "application/gzip", 422, "bundle['extra/a']"),
    ("empty-zip-body", b"", "application/zip", 400, "body"),
    ("empty-tar-body", b"", "application/gzip", 400, "body"),
]


@pytest.mark.parametrize(("body", "content_type", "status", "location"),
                         [c[1:] for c in INVALID_BUNDLES], ids=[c[0] for c in INVALID_BUNDLES])
def test_invalid_bundle_is_refused(home: Home, body: bytes, content_type: str,
                                   status: int, location: str | None) -> None:
    assert_problem(home.post(body, content_type), status, location)
    home.assert_stored_nothing()


@pytest.mark.parametrize(("kind", "content_type"), [
    ("zip", "application/zip"), ("tar.gz", "application/gzip"), ("tar", "application/x-tar"),
])
def test_valid_bundle_is_accepted(home: Home, kind: str, content_type: str) -> None:
    doc = with_files(base())
    files = bundle_files(doc)
    body = make_zip(files) if kind == "zip" else make_tar(files, "w:gz" if kind == "tar.gz"
                                                          else "w")
    r = home.post(body, content_type)
    assert r.status_code == 202, r.text
    out = r.json()
    assert out["job"]["status"] == "queued"
    assert r.headers["location"] == f"/api/v1/jobs/{out['job']['id']}"
    assert "idempotent-replayed" not in r.headers
    assert wait_for_job(home.client, out["job"]["id"])["status"] == "succeeded"
    stored = home.stored_files(out["session"]["id"])
    assert set(stored) == set(files)
    store = BlobStore(home.client.app.state.settings.blob_dir)  # type: ignore[attr-defined]
    assert store.path(stored["rgb/000002.png"].sha256).read_bytes() == RGB
    assert store.path(stored["depth/000002.png"].sha256).read_bytes() == DEPTH
    assert {f.kind for p, f in stored.items() if p.startswith("depth/")} == {"depth"}
    assert stored["cloud.ply"].kind == "cloud"
    assert stored["manifest.json"].kind == "other"
    home.assert_stored_nothing(sessions=1)


# ---------------------------------------------------------------- images (issue 3)


def _with(name: str, data: bytes) -> bytes:
    return make_zip({**GOOD_FILES, name: data})


SMALL = (H // 2, W // 2)
BAD_IMAGES = [
    ("depth-wrong-size", _with("depth/000001.png", encoded(np.zeros(SMALL, np.uint16))),
     "frames[1].depth"),
    ("depth-8-bit", _with("depth/000002.png", encoded(np.zeros((H, W), np.uint8))),
     "frames[2].depth"),
    ("depth-rgb", _with("depth/000003.png", encoded(np.zeros((H, W, 3), np.uint8))),
     "frames[3].depth"),
    ("depth-jpeg", _with("depth/000000.png", encoded(np.zeros((H, W), np.uint8), "JPEG")),
     "frames[0].depth"),
    ("depth-corrupt-png", _with("depth/000004.png", DEPTH[:40] + b"\0" * 16 + DEPTH[56:]),
     "frames[4].depth"),
    ("depth-truncated-png", _with("depth/000001.png", DEPTH[: len(DEPTH) // 2]),
     "frames[1].depth"),
    ("depth-not-an-image", _with("depth/000002.png", b"\x89PNG\r\n\x1a\n fake bytes"),
     "frames[2].depth"),
    ("rgb-wrong-size", _with("rgb/000003.png", encoded(np.zeros((*SMALL, 3), np.uint8))),
     "frames[3].rgb"),
    ("rgb-16-bit", _with("rgb/000000.png", DEPTH), "frames[0].rgb"),
    ("rgb-truncated-jpeg",
     _with("rgb/000001.png", encoded(np.random.default_rng(0).integers(
         0, 255, (H, W, 3), dtype=np.uint8), "JPEG")[:5000]), "frames[1].rgb"),
    ("rgb-empty", _with("rgb/000002.png", b""), "frames[2].rgb"),
]


@pytest.mark.parametrize(("body", "location"), [c[1:] for c in BAD_IMAGES],
                         ids=[c[0] for c in BAD_IMAGES])
def test_bad_image_is_refused(home: Home, body: bytes, location: str) -> None:
    assert_problem(home.post(body, "application/zip"), 422, location)
    home.assert_stored_nothing()


def test_jpeg_rgb_and_float_tiff_depth_are_accepted(home: Home) -> None:
    files = dict(GOOD_FILES)
    files["rgb/000000.png"] = encoded(np.full((H, W, 3), 7, np.uint8), "JPEG")
    files["depth/000001.png"] = encoded(
        np.random.default_rng(1).uniform(0.5, 3.0, (H, W)).astype(np.float32), "TIFF")
    r = home.post(make_zip(files), "application/zip")
    assert r.status_code == 202, r.text
    assert wait_for_job(home.client, r.json()["job"]["id"])["status"] == "succeeded"
    home.assert_stored_nothing(sessions=1)


@pytest.mark.parametrize(("value", "status"), [(b"0.0", 422), (b"-1000.0", 422),
                                               (b"1e999", 422), (b"NaN", 400)])
def test_zero_or_nan_depth_scale_is_refused(home: Home, value: bytes, status: int) -> None:
    body = raw(base()).replace(b'"depth_scale": 1000.0', b'"depth_scale": ' + value)
    location = "cameras.head.depth_scale" if status == 422 else "body"
    assert_problem(home.post(body), status, location)
    home.assert_stored_nothing()


def test_2d_only_in_a_bare_manifest_is_refused(home: Home) -> None:
    doc = with_files(base())
    _two_d_only(doc)
    assert_problem(home.post_doc(doc), 422, "frames[0].detections[0].box3d")
    home.assert_stored_nothing()


# ---------------------------------------------------------------- limits (own app)


@pytest.fixture
def limited(backend: str, tmp_path: Path) -> Iterator[Callable[..., Home]]:
    """Build apps with lowered limits over the module's database."""
    with ExitStack() as stack:
        made = 0

        def make(**overrides: Any) -> Home:
            nonlocal made
            made += 1
            client = stack.enter_context(serve(tmp_path / f"app-{made}", backend, **overrides))
            return Home.create(client)

        yield make


ZEROS = b"\0" * (2 * 1024 * 1024)


def test_zip_bomb_ratio_is_refused(limited: Callable[..., Home]) -> None:
    home = limited(max_compression_ratio=20)
    body = make_zip({**GOOD_FILES, "rgb/zeros.bin": ZEROS})
    assert len(body) < 50_000
    assert_problem(home.post(body, "application/zip"), 413, "bundle['rgb/zeros.bin']")
    home.assert_stored_nothing()


def test_tar_bomb_ratio_is_refused_before_unpacking(limited: Callable[..., Home]) -> None:
    home = limited(max_compression_ratio=20)
    body = make_tar({**GOOD_FILES, "rgb/zeros.bin": ZEROS})
    assert len(body) < 50_000
    assert_problem(home.post(body, "application/gzip"), 413, "bundle['rgb/zeros.bin']")
    home.assert_stored_nothing()


@pytest.mark.parametrize("kind", ["zip", "tar.gz"])
def test_bundle_unpacking_beyond_the_size_limit_is_refused(
    limited: Callable[..., Home], kind: str,
) -> None:
    home = limited(max_unpacked_bytes=256 * 1024)
    files = {**GOOD_FILES, "rgb/zeros.bin": b"\0" * (512 * 1024)}
    body = make_zip(files) if kind == "zip" else make_tar(files)
    assert len(body) < 50_000
    r = home.post(body, "application/zip" if kind == "zip" else "application/gzip")
    assert_problem(r, 413, "body")
    home.assert_stored_nothing()


def _patch_zip(body: bytes, name: str, local_at: int, central_at: int, value: int,
               width: int) -> bytes:
    """The zip with one header field of entry ``name`` rewritten, in the local header (at
    ``local_at``) and in the central directory (at ``central_at``)."""
    data = bytearray(body)
    with zipfile.ZipFile(io.BytesIO(body)) as archive:
        local = archive.getinfo(name).header_offset
    assert data[local:local + 4] == b"PK\x03\x04"
    data[local + local_at:local + local_at + width] = value.to_bytes(width, "little")
    central = data.find(b"PK\x01\x02")
    while central >= 0:
        name_len = int.from_bytes(data[central + 28:central + 30], "little")
        if data[central + 46:central + 46 + name_len] == name.encode():
            data[central + central_at:central + central_at + width] = value.to_bytes(
                width, "little")
            return bytes(data)
        central = data.find(b"PK\x01\x02", central + 4)
    raise AssertionError(f"{name} not in the central directory")


def _lie_about_size(name: str) -> bytes:
    """A bomb that claims 1000 bytes for 2 MiB of zeros."""
    return _patch_zip(make_zip({**GOOD_FILES, name: ZEROS}), name, 22, 24, 1000, 4)


def _compression_method(name: str, method: int) -> bytes:
    return _patch_zip(make_zip(GOOD_FILES), name, 8, 10, method, 2)


def _encrypted(name: str) -> bytes:
    return _patch_zip(make_zip(GOOD_FILES), name, 6, 8, 0x1, 2)


def _bad_crc(name: str) -> bytes:
    return _patch_zip(make_zip(GOOD_FILES), name, 14, 16, 0xDEADBEEF, 4)


CORRUPT_ZIPS = [
    ("entry-larger-than-its-header", _lie_about_size("rgb/zeros.bin"), "rgb/zeros.bin"),
    ("unknown-compression", _compression_method("rgb/000001.png", 99), "rgb/000001.png"),
    ("unknown-compression-manifest", _compression_method("manifest.json", 99), "manifest.json"),
    ("encrypted-entry", _encrypted("depth/000002.png"), "depth/000002.png"),
    ("encrypted-manifest", _encrypted("manifest.json"), "manifest.json"),
    ("bad-crc", _bad_crc("cloud.ply"), "cloud.ply"),
    ("bad-crc-manifest", _bad_crc("manifest.json"), "manifest.json"),
]


@pytest.mark.parametrize(("body", "name"), [c[1:] for c in CORRUPT_ZIPS],
                         ids=[c[0] for c in CORRUPT_ZIPS])
def test_corrupt_zip_entry_is_refused(home: Home, body: bytes, name: str) -> None:
    """Headers are not trusted: a lying or unreadable entry is a 4xx, never a crash."""
    assert_problem(home.post(body, "application/zip"), 422, f"bundle[{name!r}]")
    home.assert_stored_nothing()


def _chunks(body: bytes, size: int) -> Iterator[bytes]:
    for i in range(0, len(body), size):
        yield body[i:i + size]


def test_upload_over_the_limit_with_content_length_is_413(
    limited: Callable[..., Home],
) -> None:
    home = limited(max_upload_bytes=4096)
    body = raw(manifest(objects=[("cup", [2.0, 0.0, 0.8])], frames=40))
    assert len(body) > 4096
    r = home.post(body)
    assert r.request.headers["content-length"] == str(len(body))
    assert_problem(r, 413, "body")
    home.assert_stored_nothing()


def test_chunked_upload_over_the_limit_is_413(limited: Callable[..., Home]) -> None:
    home = limited(max_upload_bytes=4096)
    body = raw(manifest(objects=[("cup", [2.0, 0.0, 0.8])], frames=40))
    r = home.client.post(home.sessions, content=_chunks(body, 1000),
                         headers={**ADMIN_HEADERS, "Content-Type": "application/json"})
    assert "content-length" not in r.request.headers
    assert r.request.headers["transfer-encoding"] == "chunked"
    assert_problem(r, 413, "body")
    home.assert_stored_nothing()


def test_chunked_upload_under_the_limit_is_accepted(limited: Callable[..., Home]) -> None:
    home = limited(max_upload_bytes=64 * 1024)
    r = home.client.post(home.sessions, content=_chunks(raw(base()), 500),
                         headers={**ADMIN_HEADERS, "Content-Type": "application/json"})
    assert "content-length" not in r.request.headers
    assert r.status_code == 202, r.text
    assert wait_for_job(home.client, r.json()["job"]["id"])["status"] == "succeeded"
    home.assert_stored_nothing(sessions=1)


def test_manifest_over_the_manifest_limit_is_413(limited: Callable[..., Home]) -> None:
    home = limited(max_manifest_bytes=2048)
    assert_problem(home.post(raw(base())), 413, "body")
    assert_problem(home.post(make_zip(GOOD_FILES), "application/zip"), 413, "manifest.json")
    home.assert_stored_nothing()


def test_too_many_entries_is_413(limited: Callable[..., Home]) -> None:
    home = limited(max_archive_entries=5)
    assert_problem(home.post(make_zip(GOOD_FILES), "application/zip"), 413, "body")
    home.assert_stored_nothing()


# ---------------------------------------------------------------- idempotency


def assert_replayed(first: Any, again: Any) -> None:
    assert first.status_code == 202, first.text
    assert "idempotent-replayed" not in first.headers
    assert again.status_code == 202, again.text
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json()["session"]["id"] == first.json()["session"]["id"]
    assert again.json()["job"]["id"] == first.json()["job"]["id"]
    assert again.headers["location"] == first.headers["location"]


def test_same_body_twice_is_one_session(home: Home) -> None:
    body = raw(base())
    assert_replayed(home.post(body), home.post(body))
    home.assert_stored_nothing(sessions=1)


def test_same_bundle_twice_is_one_session(home: Home) -> None:
    body = make_zip(GOOD_FILES)
    assert_replayed(home.post(body, "application/zip"), home.post(body, "application/zip"))
    home.assert_stored_nothing(sessions=1)


def test_idempotency_key(home: Home) -> None:
    body = raw(base())
    key = {"Idempotency-Key": "patrol-2026-12-01-0800"}
    first = home.post(body, **key)
    assert_replayed(first, home.post(body, **key))
    home.assert_stored_nothing(sessions=1)

    other = base()
    other["name"] = "another patrol"
    assert_problem(home.post_doc(other, **key), 422, "header.idempotency-key")
    home.assert_stored_nothing(sessions=1)

    # the other body under a key of its own is a new session
    fresh = home.post_doc(other, **{"Idempotency-Key": "another"})
    assert fresh.status_code == 202, fresh.text
    assert fresh.json()["session"]["id"] != first.json()["session"]["id"]
    home.assert_stored_nothing(sessions=2)


def test_idempotency_key_too_long_is_422(home: Home) -> None:
    assert_problem(home.post(raw(base()), **{"Idempotency-Key": "k" * 201}), 422,
                   "header.idempotency-key")
    home.assert_stored_nothing()


def test_empty_idempotency_key_is_no_key(home: Home) -> None:
    """``Idempotency-Key:`` with no value: every distinct upload is its own session."""
    first = home.post(raw(base()), **{"Idempotency-Key": ""})
    other = base()
    other["name"] = "another patrol"
    second = home.post_doc(other, **{"Idempotency-Key": ""})
    assert first.status_code == second.status_code == 202, (first.text, second.text)
    assert first.json()["session"]["id"] != second.json()["session"]["id"]
    home.assert_stored_nothing(sessions=2)
