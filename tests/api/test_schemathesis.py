"""Property-based tests of the whole API from its OpenAPI schema (schemathesis), in-process
over ASGI on SQLite: no 5xx, and every 4xx is an RFC 9457 problem document.

Each generated case is sent twice: as generated, and aimed at the seeded site ``home`` with
the ids of its real session, object, job and alarm, so that the GET routes reach data.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tarfile
import tempfile
import uuid
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from app.api.app import create_app
from app.db.database import Database
from app.db.migrate import upgrade
from tests.conftest import ADMIN_HEADERS, make_settings, wait_for_job
from tests.factories import manifest


@dataclass(frozen=True)
class Seed:
    site: str
    session_id: str
    job_id: str
    object_id: str
    alarm_id: str
    token_id: str


SEED: dict[str, Seed] = {}

# schemathesis' lazy ``from_fixture`` loader does not run under pytest 9 (it sets the
# removed ``Node._nodeid``), so the schema is built at import from the app's own OpenAPI
# document. Nothing is created on disk until the module's fixture runs; the app's
# database handle connects on first use.
DATA_DIR = Path(tempfile.gettempdir()) / f"objmap-schemathesis-{os.getpid()}-{uuid.uuid4().hex[:8]}"
DB_URL = f"sqlite:///{DATA_DIR / 'objmap.db'}"
DATABASE = Database.connect(DB_URL)
APP = create_app(make_settings(DATA_DIR, DB_URL, in_process_worker=False), DATABASE)
schema = schemathesis.openapi.from_dict(APP.openapi())
schema.app = APP  # requests go through the ASGI app, no network


def _payload(value: Any) -> bytes:
    if isinstance(value, bytes):
        return value
    data = getattr(value, "data", None)  # schemathesis' Binary
    if isinstance(data, bytes):
        return data
    return json.dumps(value, default=str).encode()


# Bundles: the generated body becomes the manifest.json of a real archive, so that the
# generated data reaches the manifest checks behind the archive checks.
@schemathesis.serializer("application/zip")
def _zip_bundle(ctx: Any, value: Any) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("manifest.json", _payload(value))
    return buffer.getvalue()


@schemathesis.serializer("application/x-tar", "application/gzip")
def _tar_bundle(ctx: Any, value: Any) -> bytes:
    data = _payload(value)
    buffer = io.BytesIO()
    gzip = "gzip" in (ctx.case.media_type or "")
    with tarfile.open(fileobj=buffer, mode="w:gz" if gzip else "w") as archive:
        info = tarfile.TarInfo("manifest.json")
        info.size = len(data)
        archive.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


@pytest.fixture(scope="module", autouse=True)
def seeded() -> Iterator[Seed]:
    """Site ``home`` with one processed session, an object, an alarm and a token."""
    DATA_DIR.mkdir(parents=True)
    try:
        upgrade(DB_URL)
        # seed through a second app with its worker, so that the session is processed
        seed_db = Database.connect(DB_URL)
        try:
            app = create_app(make_settings(DATA_DIR / "seed", DB_URL), seed_db)
            with TestClient(app) as client:
                SEED["home"] = seed(client)
        finally:
            seed_db.dispose()
        yield SEED["home"]
    finally:
        DATABASE.dispose()
        shutil.rmtree(DATA_DIR, ignore_errors=True)


def seed(client: TestClient) -> Seed:
    assert client.put("/api/v1/sites/home", json={"name": "Home"},
                      headers=ADMIN_HEADERS).status_code == 201
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8])])
    r = client.post("/api/v1/sites/home/sessions", json=doc, headers=ADMIN_HEADERS)
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job"]["id"])["status"] == "succeeded"
    objects = client.get("/api/v1/sites/home/objects", headers=ADMIN_HEADERS).json()
    assert objects
    alarm = client.post("/api/v1/sites/home/alarms", headers=ADMIN_HEADERS,
                        json={"fired_at": "2026-12-01T07:00:00Z"}).json()["alarm"]
    token = client.post("/api/v1/sites/home/tokens", json={"name": "robot"},
                        headers=ADMIN_HEADERS).json()
    return Seed("home", r.json()["session"]["id"], r.json()["job"]["id"], objects[0]["id"],
                alarm["id"], token["id"])


def problem_documents(ctx: Any, response: Any, case: Any) -> None:
    """Every 4xx answer is ``application/problem+json`` with type, title, status, detail."""
    if not 400 <= response.status_code < 500:
        return
    content_type = (response.headers.get("content-type") or [""])[0]
    assert content_type.startswith("application/problem+json"), (
        f"{response.status_code} with Content-Type {content_type!r}")
    doc = json.loads(response.content)
    missing = {"type", "title", "status", "detail"} - set(doc)
    assert not missing, f"problem document without {sorted(missing)}: {doc}"
    assert doc["status"] == response.status_code, doc
    for key in ("type", "title", "detail"):
        assert isinstance(doc[key], str) and doc[key], doc
    for error in doc.get("errors") or ():
        assert {"location", "message", "type"} <= set(error), doc


CHECKS = [not_a_server_error, problem_documents]
ID_PARAMS = {"session_id": "session_id", "job_id": "job_id", "object_id": "object_id",
             "alarm_id": "alarm_id", "token_id": "token_id"}


def aimed_at_seed(case: Any) -> bool:
    """Point the case at the seeded site and its real ids; False if it names none."""
    seed = SEED["home"]
    changed = False
    path = case.path_parameters or {}
    if "site" in path:
        path["site"] = seed.site
        changed = True
    for name, attr in ID_PARAMS.items():
        if name in path:
            path[name] = getattr(seed, attr)
            changed = True
    query = case.query or {}
    for name in ("from", "to", "session"):
        if name in query:
            query[name] = seed.session_id
            changed = True
    return changed


@schema.parametrize()
@settings(max_examples=12, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
def test_api(case: Any) -> None:
    response = case.call(headers=ADMIN_HEADERS)
    case.validate_response(response, checks=CHECKS, headers=ADMIN_HEADERS)
    if case.method.upper() == "DELETE":
        return  # revoking the seeded token would take it from the next cases
    if aimed_at_seed(case):
        response = case.call(headers=ADMIN_HEADERS)
        case.validate_response(response, checks=CHECKS, headers=ADMIN_HEADERS)
