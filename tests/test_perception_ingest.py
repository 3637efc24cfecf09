"""RGB-D sessions end to end: an L2 bundle (2D boxes + depth) is accepted, its files go
to the blob store, the worker lifts its detections once and the map update uses them,
with the depth grids for occlusion-aware visibility when it is on (skipped without
../shared)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.blobs import BlobStore
from app.db import files
from app.db.database import Database
from app.db.models import DetectionRecord, SessionPerception
from app.evaluation_run import evaluate_scenario
from app.services.perceive import load_grids
from tests.conftest import ADMIN_HEADERS, migrated_database, serve, shared_data, wait_for_job

L2_GAP = 0.01  # measured: box3d 0.951, L2 0.951 (0.765 before partial detections); issue 3: 0.05


def test_l2_bundle_is_lifted_once_and_processed(client: TestClient) -> None:
    bundle = shared_data("sim-public", "public-a", "bundles", "005.zip")
    r = client.put("/api/v1/sites/home", json={"name": "Home"}, headers=ADMIN_HEADERS)
    assert r.status_code in (200, 201), r.text
    r = client.post("/api/v1/sites/home/sessions", content=bundle.read_bytes(),
                    headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    session_id = r.json()["session"]["id"]
    job = wait_for_job(client, r.json()["job"]["id"], timeout=120)
    assert job["status"] == "succeeded", job
    database: Database = client.app.state.database  # type: ignore[attr-defined]
    with database.reading() as db:
        stored = files.of_session(db, session_id)
        lifted = db.scalar(select(func.count()).select_from(DetectionRecord).where(
            DetectionRecord.session_id == session_id, DetectionRecord.lifted))
        partial = db.scalar(select(func.count()).select_from(DetectionRecord).where(
            DetectionRecord.session_id == session_id, DetectionRecord.partial))
        unlifted_flags = db.scalar(select(func.count()).select_from(DetectionRecord).where(
            DetectionRecord.session_id == session_id, ~DetectionRecord.lifted,
            DetectionRecord.partial.is_not(None)))
        perception = db.get(SessionPerception, session_id)
    assert sum(f.kind == "depth" for f in stored.values()) == 169
    # the depth grids are kept only for OBJMAP_DEPTH_VISIBILITY (off by default)
    assert perception is not None and perception.depth_grids_sha256 is None
    assert perception.summary["lifted"] == lifted and lifted > 50
    # boxes cut by the image border or implausible for their label are stored partial
    assert perception.summary["partial"] == partial and 0 < partial < lifted // 2
    assert unlifted_flags == 0
    objects = client.get("/api/v1/sites/home/objects", headers=ADMIN_HEADERS).json()
    assert len(objects) > 10
    assert client.get(f"/api/v1/jobs/{job['id']}", headers=ADMIN_HEADERS).json()[
        "status"] == "succeeded"


@pytest.mark.slow
# app/db/results.py (in progress elsewhere) calls Result.tuples(), deprecated in SQLAlchemy
# 2.1; the suite turns warnings into errors
@pytest.mark.filterwarnings("ignore::sqlalchemy.exc.SADeprecationWarning")
def test_public_a_with_the_l2_bundle_scores_near_box3d(tmp_path: Path) -> None:
    folder = shared_data("sim-public", "public-a")
    box3d = evaluate_scenario(folder)
    l2 = evaluate_scenario(folder, bundles=True)
    assert l2["sessions"] == box3d["sessions"]
    assert l2["change_f1"] >= box3d["change_f1"] - L2_GAP, (box3d["change_f1"], l2["pairs"])


def test_depth_grids_are_kept_for_the_depth_visibility_test(
        tmp_path: Path, postgres_available: bool) -> None:
    bundle = shared_data("sim-public", "public-a", "bundles", "005.zip")
    with migrated_database("sqlite", tmp_path, postgres_available) as url, \
            serve(tmp_path / "app", url, depth_visibility=True, geometry=False) as client:
        client.put("/api/v1/sites/home", json={"name": "Home"}, headers=ADMIN_HEADERS)
        r = client.post("/api/v1/sites/home/sessions", content=bundle.read_bytes(),
                        headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
        job = wait_for_job(client, r.json()["job"]["id"], timeout=120)
        assert job["status"] == "succeeded", job
        database: Database = client.app.state.database  # type: ignore[attr-defined]
        with database.reading() as db:
            perception = db.get(SessionPerception, r.json()["session"]["id"])
        assert perception is not None and perception.depth_grids_sha256 is not None
        settings = client.app.state.settings  # type: ignore[attr-defined]
        grids = load_grids(database, BlobStore(settings.blob_dir), r.json()["session"]["id"])
        assert grids is not None and len(grids) == perception.summary["frames"]
