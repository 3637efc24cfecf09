"""The geometric step counts its own sessions: patrols without depth between two RGB-D
patrols do not age the appearance models or latent geometry (``latent_sessions``)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from app.blobs import BlobStore
from app.db import geometry, sessions, sightings, sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.domain.appearance import Sighting
from app.services.geometry import GeometryRunner, GeometrySettings
from tests.conftest import make_settings, store_manifest
from tests.factories import manifest

START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def test_sessions_without_depth_do_not_age_geometry(tmp_path: Path, sqlite_url: str) -> None:
    upgrade(sqlite_url)
    settings = make_settings(tmp_path, sqlite_url, in_process_worker=False)
    database = Database.connect(sqlite_url)
    try:
        with database.writing() as db:
            site = sites.create(db, "home", "Home", 0.3)
        for day in range(5):  # RGB-D, three JSON-only patrols, RGB-D
            store_manifest(database, site, manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                                                    start=START + timedelta(days=day),
                                                    name=f"d{day}"), settings)
        with database.writing() as db:
            order = sessions.in_time_order(db, "home")
            for record in (order[0], order[4]):
                geometry.add_reconstruction(db, record.id, START, "0" * 64,
                                            {"voxel_size": 0.015, "points": 1000})
            sightings.replace(db, "home", order[0].id, 0, [Sighting(
                7, "latent", np.zeros(3), np.ones(3), 0.0, 50, (np.ones(4),))])

        runner = GeometryRunner(database, BlobStore(settings.blob_dir),
                                GeometrySettings(voxel_size=0.015))
        runner.load(order, kept=4)
        assert dict(runner.models.last_seen) == {7: 0}
        # the last patrol is the second with depth: one session after the first, not four
        assert runner._geo_seq == {order[0].id: 0, order[4].id: 1}
    finally:
        database.dispose()
