"""RGB-D sessions end to end: an L2 bundle (2D boxes + depth) is accepted, its files go
to the blob store, the worker lifts its detections once and the map update uses them,
with the depth grids for occlusion-aware visibility (on unless
``OBJMAP_DEPTH_VISIBILITY=false``), at the finest cell that fits their budget (skipped
without ../shared)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from app.blobs import BlobStore
from app.db import files
from app.db import sessions as session_repo
from app.db.database import Database
from app.db.models import DetectionRecord, SessionPerception, SessionRecord
from app.evaluation_run import evaluate_scenario
from app.services.perceive import load_grids
from app.settings import Settings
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
    # the depth grids of the occlusion test: a short session keeps the default cell
    assert perception is not None and perception.depth_grids_sha256 is not None
    assert perception.summary["depth_grid_cell"] == 4
    assert perception.summary["lifted"] == lifted and lifted > 50
    # boxes cut by the image border or implausible for their label are stored partial
    assert perception.summary["partial"] == partial and 0 < partial < lifted // 2
    assert unlifted_flags == 0
    objects = client.get("/api/v1/sites/home/objects", headers=ADMIN_HEADERS).json()
    assert len(objects) > 10
    assert client.get(f"/api/v1/jobs/{job['id']}", headers=ADMIN_HEADERS).json()[
        "status"] == "succeeded"
    # the map update sees a lifted session (partial flags, 2D boxes) even when none of
    # its boxes is partial
    with database.writing() as db:
        db.execute(update(DetectionRecord).where(DetectionRecord.session_id == session_id)
                   .values(partial=False))
    with database.reading() as db:
        record = db.get(SessionRecord, session_id)
        assert record is not None
        arrays = session_repo.load_arrays(db, record)
    assert arrays.det_partial is not None and not arrays.det_partial.any()
    observations = arrays.observations()
    det = observations.detections
    assert det.partial is not None and det.bbox is not None
    assert np.isfinite(det.bbox).all()
    assert det.from_depth
    # and the 2D boxes the lifting left out (low confidence) as its glimpses
    assert observations.glimpses is not None
    assert len(observations.glimpses) == arrays.n_detections - len(det) > 0
    # with most of its rows uploaded 3D boxes and only some lifted, it is no session of
    # lifted boxes: the map update keeps the rules of 3D boxes (the partial flags stay)
    with database.writing() as db:
        db.execute(update(DetectionRecord).where(DetectionRecord.session_id == session_id,
                                                 DetectionRecord.idx % 3 != 0)
                   .values(lifted=False))
    with database.reading() as db:
        record = db.get(SessionRecord, session_id)
        assert record is not None
        mixed = session_repo.load_arrays(db, record)
    assert mixed.det_lifted is not None and 0 < mixed.det_lifted.sum() < mixed.n_detections
    det = mixed.observations().detections
    assert det.lifted is not None and det.partial is not None and not det.from_depth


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


def test_depth_visibility_is_on_unless_the_environment_turns_it_off(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OBJMAP_DEPTH_VISIBILITY", raising=False)
    assert Settings().depth_visibility is True
    monkeypatch.setenv("OBJMAP_DEPTH_VISIBILITY", "false")
    assert Settings().depth_visibility is False


def _perceived(tmp_path: Path, postgres_available: bool, **overrides: object
               ) -> tuple[SessionPerception | None, object]:
    """public-a's L2 session (169 frames of 320 x 240) through a service with
    ``overrides``: its perception row and its stored depth grids."""
    bundle = shared_data("sim-public", "public-a", "bundles", "005.zip")
    with migrated_database("sqlite", tmp_path, postgres_available) as url, \
            serve(tmp_path / "app", url, geometry=False, **overrides) as client:
        client.put("/api/v1/sites/home", json={"name": "Home"}, headers=ADMIN_HEADERS)
        r = client.post("/api/v1/sites/home/sessions", content=bundle.read_bytes(),
                        headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
        job = wait_for_job(client, r.json()["job"]["id"], timeout=120)
        assert job["status"] == "succeeded", job
        database: Database = client.app.state.database  # type: ignore[attr-defined]
        with database.reading() as db:
            perception = db.get(SessionPerception, r.json()["session"]["id"])
        settings = client.app.state.settings  # type: ignore[attr-defined]
        grids = load_grids(database, BlobStore(settings.blob_dir), r.json()["session"]["id"])
    return perception, grids


def test_a_session_too_long_for_the_grid_budget_gets_a_coarser_cell(
        tmp_path: Path, postgres_available: bool) -> None:
    """At 4 pixels the session's grids take 169 x 60 x 80 float16 (1.6 MB); under a
    0.5 MiB budget they are stored at 8 (30 x 40 a frame, 0.4 MB), the finest that fits."""
    budget = 0.5
    perception, grids = _perceived(tmp_path, postgres_available, depth_grid_budget_mb=budget)
    assert perception is not None and perception.depth_grids_sha256 is not None
    assert perception.summary["depth_grid_cell"] == 8
    assert grids is not None and len(grids) == perception.summary["frames"] == 169
    assert grids.cell == 8 and grids.depth.shape == (169, 30, 40)
    assert grids.depth.nbytes <= budget * 1024 * 1024
    assert grids.has_depth.all() and np.isfinite(grids.depth).mean() > 0.5


def test_no_depth_grids_with_depth_visibility_off(
        tmp_path: Path, postgres_available: bool) -> None:
    perception, grids = _perceived(tmp_path, postgres_available, depth_visibility=False)
    assert perception is not None and perception.depth_grids_sha256 is None
    assert perception.summary["depth_grid_cell"] is None and grids is None
