"""Evidence snapshots and frame storage (issue 3 items 4 and 5), on SQLite and PostgreSQL:
bundles with small generated PNG frames, the snapshot crop, diff evidence links,
retention, deleting a session, orphan blobs."""

from __future__ import annotations

import io
import json
import os
import time
import zipfile
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import select

from app.blobs import BlobStore
from app.db import files
from app.db.database import Database
from app.db.models import Event, ObjectEvidence, SessionFile
from app.services import evidence, storage
from app.settings import Settings
from tests.conftest import ADMIN_HEADERS, wait_for_job
from tests.factories import manifest

API = "/api/v1/sites/home"
BOX = [300.0, 200.0, 380.0, 260.0]  # 80 × 60 px
START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def png(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="PNG", compress_level=1)
    return out.getvalue()


def bundle(objects: list[tuple[str, list[float]]], start: datetime, seed: int,
           rgb: bool = True) -> bytes:
    doc = manifest(objects=objects, start=start, frames=3, name=f"patrol {seed}")
    images = {}
    for i, frame in enumerate(doc["frames"]):
        for det in frame["detections"]:
            det["bbox"] = BOX
        if rgb:
            frame["rgb"] = f"rgb/{i:06d}.png"
            images[frame["rgb"]] = png(seed * 100 + i)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("manifest.json", json.dumps(doc))
        for name, data in images.items():
            z.writestr(name, data)
    return out.getvalue()


def upload(client: TestClient, body: bytes) -> str:
    r = client.post(f"{API}/sessions", content=body,
                    headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job"]["id"])
    assert job["status"] == "succeeded", job
    return str(r.json()["session"]["id"])


def objects(client: TestClient) -> dict[str, dict[str, Any]]:
    listed = client.get(f"{API}/objects", headers=ADMIN_HEADERS).json()
    return {o["label"]: o for o in listed}


def site(client: TestClient) -> None:
    r = client.put(API, json={"name": "Home"}, headers=ADMIN_HEADERS)
    assert r.status_code in (200, 201), r.text


def test_snapshot_and_diff_evidence(client: TestClient) -> None:
    site(client)
    first = upload(client, bundle([("cup", [2.0, 0.0, 0.8])], START, 1))
    second = upload(client, bundle([("laptop", [2.5, 0.5, 0.8])], START + timedelta(days=1), 2))
    cup = objects(client)["cup"]["id"]
    r = client.get(f"{API}/objects/{cup}/snapshot", headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/jpeg"
    with Image.open(io.BytesIO(r.content)) as image:
        assert image.format == "JPEG"
        left, top, right, bottom = evidence.crop_box(tuple(BOX), 640, 480)  # type: ignore[arg-type]
        assert image.size == (right - left, bottom - top) == (104, 84)
    assert f"session={first}" in r.headers["x-objmap-evidence"]

    d = client.get(f"{API}/diff", params={"from": first, "to": second},
                   headers=ADMIN_HEADERS).json()
    by_type = {c["type"]: c for c in d["changes"]}
    assert "new" in by_type, d
    new = by_type["new"]["evidence"]
    assert new["before"] is None and new["after"].endswith(f"snapshot?session={second}")
    # the cup, missing or unobserved (out of the second patrol's view): its last sight
    gone = next(c for c in d["changes"] if c["label"] == "cup")["evidence"]
    assert gone["after"] is None and gone["before"].endswith(f"snapshot?session={first}")
    for link in (new["after"], gone["before"]):
        got = client.get(link, headers=ADMIN_HEADERS)
        assert got.status_code == 200 and got.headers["content-type"] == "image/jpeg"
    # the best observation up to the first session: the laptop was not there yet
    laptop = objects(client)["laptop"]["id"]
    r = client.get(f"{API}/objects/{laptop}/snapshot", params={"session": first},
                   headers=ADMIN_HEADERS)
    assert r.status_code == 404 and r.headers["content-type"].startswith(
        "application/problem+json")
    # the event of the second session links to a snapshot, for the HA image entity
    database: Database = client.app.state.database  # type: ignore[attr-defined]
    with database.reading() as db:
        payloads = [e.payload for e in db.scalars(select(Event).where(
            Event.type == "changes.detected"))]
    assert payloads, "the second session's changes.detected event"
    links = payloads[-1].get("data", payloads[-1])["links"]
    snapshot = urlsplit(links["snapshot"])
    assert snapshot.path.endswith(f"/objects/{laptop}/snapshot"), links
    query = parse_qs(snapshot.query)
    assert query["session"] == [second] and query["expires"] and query["sig"], links
    # signed: Home Assistant's image entity and a phone open it without the token
    opened = client.get(f"{snapshot.path}?{snapshot.query}")
    assert opened.status_code == 200 and opened.headers["content-type"] == "image/jpeg"
    forged = {"session": second, "expires": query["expires"][0], "sig": "0" * 64}
    expired = {"session": second, "expires": "1000", "sig": query["sig"][0]}
    other = {"session": second, "expires": query["expires"][0], "sig": query["sig"][0]}
    for path, params in ((snapshot.path, forged), (snapshot.path, expired),
                         (f"{API}/objects/{cup}/snapshot", other), (snapshot.path, {})):
        refused = client.get(path, params=params)
        assert refused.status_code == 401, (path, params, refused.text)


def test_snapshot_404_without_rgb(client: TestClient) -> None:
    site(client)
    upload(client, bundle([("cup", [2.0, 0.0, 0.8])], START, 3, rgb=False))
    cup = objects(client)["cup"]["id"]
    r = client.get(f"{API}/objects/{cup}/snapshot", headers=ADMIN_HEADERS)
    assert r.status_code == 404, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert client.get(f"{API}/objects/999999/snapshot", headers=ADMIN_HEADERS).status_code == 404


def test_retention_keeps_the_map_and_diffs(client: TestClient, settings: Settings) -> None:
    site(client)
    old = upload(client, bundle([("cup", [2.0, 0.0, 0.8])], START, 4))
    new = upload(client, bundle([("cup", [2.0, 0.0, 0.8]), ("book", [2.2, -0.4, 0.8])],
                                datetime.now(UTC) - timedelta(hours=1), 5))
    database: Database = client.app.state.database  # type: ignore[attr-defined]
    blobs = BlobStore(settings.blob_dir)
    with database.reading() as db:
        old_blobs = {f.sha256 for f in files.of_session(db, old).values() if f.kind == "rgb"}
    before_diff = client.get(f"{API}/diff", params={"from": old, "to": new},
                             headers=ADMIN_HEADERS).json()
    before_objects = objects(client)
    assert storage.expire_frames(database, days=7) == 3
    with database.reading() as db:
        assert {f.kind for f in files.of_session(db, old).values()} == {"other"}  # manifest
        assert sum(f.kind == "rgb" for f in files.of_session(db, new).values()) == 3
    # the grace period spares young orphans; past it they go
    assert storage.remove_orphans(database, blobs, grace_s=3600) == 0
    assert storage.remove_orphans(database, blobs, grace_s=0, now=time.time() + 1) == 3
    assert not any(blobs.exists(d) for d in old_blobs)
    assert objects(client) == before_objects
    after_diff = client.get(f"{API}/diff", params={"from": old, "to": new},
                            headers=ADMIN_HEADERS).json()
    assert after_diff == before_diff
    # the cup's evidence of the old session is gone: its newest one is served, the old
    # session's link answers 404
    cup = before_objects["cup"]["id"]
    assert client.get(f"{API}/objects/{cup}/snapshot", headers=ADMIN_HEADERS).status_code == 200
    r = client.get(f"{API}/objects/{cup}/snapshot", params={"session": old},
                   headers=ADMIN_HEADERS)
    assert r.status_code == 404


def test_delete_session(client: TestClient, settings: Settings) -> None:
    site(client)
    keep = upload(client, bundle([("cup", [2.0, 0.0, 0.8])], START, 6))
    gone = upload(client, bundle([("cup", [2.0, 0.0, 0.8]), ("book", [2.2, -0.4, 0.8])],
                                 START + timedelta(days=1), 7))
    database: Database = client.app.state.database  # type: ignore[attr-defined]
    blobs = BlobStore(settings.blob_dir)
    with database.reading() as db:
        digests = {f.sha256 for f in files.of_session(db, gone).values()}
    assert digests and all(blobs.exists(d) for d in digests)
    assert set(objects(client)) == {"cup", "book"}
    r = client.delete(f"{API}/sessions/{gone}", headers=ADMIN_HEADERS)
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["id"])["status"] == "succeeded"
    assert not any(blobs.exists(d) for d in digests)
    assert set(objects(client)) == {"cup"}
    listed = client.get(f"{API}/sessions", headers=ADMIN_HEADERS).json()
    assert [s["id"] for s in listed] == [keep]
    with database.reading() as db:
        assert not db.scalars(select(SessionFile).where(SessionFile.session_id == gone)).all()
        assert not db.scalars(select(ObjectEvidence).where(
            ObjectEvidence.session_id == gone)).all()
    r = client.delete(f"{API}/sessions/{gone}", headers=ADMIN_HEADERS)
    assert r.status_code == 404 and r.headers["content-type"].startswith(
        "application/problem+json")


def test_orphan_blobs_are_removed(settings: Settings, database: Database) -> None:
    blobs = BlobStore(settings.blob_dir)
    digest = blobs.put_bytes(b"nobody points at me")
    old = time.time() - 7200
    os.utime(blobs.path(digest), (old, old))
    upkeep = storage.StorageUpkeep(settings.model_copy(update={"orphan_grace_seconds": 3600}))
    assert upkeep(database) == {"expired_files": 0, "orphan_blobs": 1}
    assert not blobs.exists(digest)
    assert upkeep(database) == {}  # not again before the interval
