"""The geometric step's models rebuilt from the stored sightings: latent geometry ages
only by the ``absent`` sightings of sessions that observed its place (patrols without
depth, or of another room, leave no sighting), counted in session order since it was last
shown; and a sighting's sample of points is stored to the bit."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from app.blobs import BlobStore
from app.db import geometry, sessions, sightings, sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.domain.appearance import ABSENT, Sighting
from app.services.geometry import GeometryRunner, GeometrySettings
from tests.conftest import make_settings, store_manifest
from tests.factories import manifest

START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def of(number: int, kind: str, sample: np.ndarray | None = None) -> Sighting:
    return Sighting(number, kind, np.zeros(3), np.full(3, 0.1), 0.0, 50,
                    (np.ones(4),) if kind == "latent" else (), sample)


def test_models_count_absent_sightings_in_session_order(tmp_path: Path, sqlite_url: str
                                                        ) -> None:
    upgrade(sqlite_url)
    settings = make_settings(tmp_path, sqlite_url, in_process_worker=False)
    database = Database.connect(sqlite_url)
    sample = np.array([[0.001, -0.002, 0.8], [0.012, 0.0, 0.815]])
    # per session (in time order): its sightings, or None for a patrol without depth
    log: list[list[Sighting] | None] = [
        [of(7, "latent"), of(8, "latent")], None, [of(7, ABSENT), of(8, ABSENT)], None,
        [of(7, ABSENT), of(8, "seen")], [of(7, ABSENT), of(9, "new", sample)]]
    try:
        with database.writing() as db:
            site = sites.create(db, "home", "Home", 0.3)
        for day in range(len(log)):
            store_manifest(database, site, manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                                                    start=START + timedelta(days=day),
                                                    name=f"d{day}"), settings)
        with database.writing() as db:
            order = sessions.in_time_order(db, "home")
            # stored from the last to the first: the models follow the sessions' order
            for seq in reversed(range(len(log))):
                found = log[seq]
                if found is None:
                    continue
                geometry.add_reconstruction(db, order[seq].id, START, "0" * 64,
                                            {"voxel_size": 0.015, "points": 1000})
                sightings.replace(db, "home", order[seq].id, seq, found)

        runner = GeometryRunner(database, BlobStore(settings.blob_dir),
                                GeometrySettings(voxel_size=0.015))
        # 7: each session with depth since the first observed its place without showing
        # it (the patrols without depth between them count for nothing); 8: shown again
        runner.load(order, kept=5)
        assert dict(runner.models.absent) == {7: 2}
        runner.load(order, kept=6)
        assert dict(runner.models.absent) == {7: 3}
        assert sorted(runner.models.views) == [7, 8]
        with database.reading() as db:
            (new,) = sightings.of_object(db, "home", 9)
            (first, *_) = sightings.of_object(db, "home", 7)
        assert new.box["sample"] == sample.tolist() and new.points == 50
        assert "sample" not in first.box
    finally:
        database.dispose()
