"""The basic round trip on both databases: upload, process, read the map, diff."""

from __future__ import annotations

from datetime import UTC, datetime

from fastapi.testclient import TestClient

from tests.conftest import ADMIN_HEADERS, wait_for_job
from tests.factories import manifest


def test_upload_process_and_diff(client: TestClient) -> None:
    assert client.put("/api/v1/sites/home", json={"name": "Home"},
                      headers=ADMIN_HEADERS).status_code == 201
    first = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8])],
                     start=datetime(2026, 12, 1, 8, tzinfo=UTC), name="morning")
    second = manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                      start=datetime(2026, 12, 1, 19, tzinfo=UTC), name="evening")
    jobs = []
    for doc in (first, second):
        r = client.post("/api/v1/sites/home/sessions", json=doc, headers=ADMIN_HEADERS)
        assert r.status_code == 202, r.text
        assert r.headers["location"] == f"/api/v1/jobs/{r.json()['job']['id']}"
        jobs.append(r.json()["job"]["id"])
    for job_id in jobs:
        job = wait_for_job(client, job_id)
        assert job["status"] == "succeeded", job
        assert job["progress"] == 1.0
    sessions = client.get("/api/v1/sites/home/sessions", headers=ADMIN_HEADERS).json()
    assert [s["name"] for s in sessions] == ["morning", "evening"]
    assert all(s["status"] == "processed" for s in sessions)
    d = client.get("/api/v1/sites/home/diff", headers=ADMIN_HEADERS,
                   params={"from": sessions[0]["id"], "to": sessions[1]["id"]}).json()
    assert d["counts"]["missing"] == 1
    assert [(c["type"], c["label"]) for c in d["changes"]] == [("missing", "laptop")]
    objects = client.get("/api/v1/sites/home/objects", headers=ADMIN_HEADERS).json()
    states = {o["label"]: o["state"] for o in objects}
    assert states == {"cup": "active", "laptop": "inactive"}


def test_small_json_bodies_are_bounded(client: TestClient) -> None:
    r = client.put("/api/v1/sites/big", json={"name": "x" * (2 << 20)}, headers=ADMIN_HEADERS)
    assert r.status_code == 413
    assert r.headers["content-type"].startswith("application/problem+json")
    assert client.get("/api/v1/sites/big", headers=ADMIN_HEADERS).status_code == 404
