"""A replay never resumes from a snapshot of an older ``snapshots.VERSION``: the map's
counters (absences, since_seen, age, merged_into) cannot be defaulted, so the site is
recomputed from its first session."""

from __future__ import annotations

import json
import struct
from datetime import UTC, datetime, timedelta
from pathlib import Path

from sqlalchemy import select, update

from app.db import snapshots
from app.db.models import SessionResult
from app.services.processing import process_site
from tests.conftest import site_database, store_manifest
from tests.factories import manifest

START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def _as_version(light: bytes, version: int) -> bytes:
    (size,) = struct.unpack_from("<I", light)
    header = json.loads(light[4:4 + size])
    header["version"] = version
    raw = json.dumps(header).encode()
    return struct.pack("<I", len(raw)) + raw + light[4 + size:]


def test_an_older_snapshot_is_not_resumed_from(tmp_path: Path, sqlite_url: str) -> None:
    with site_database(tmp_path, sqlite_url) as (database, site, settings):

        def patrol(day: int) -> None:
            store_manifest(database, site, manifest(
                objects=[("cup", [2.0, 0.0, 0.8])], name=f"p{day}",
                start=START + timedelta(days=day)), settings)

        patrol(0)
        patrol(1)
        assert process_site(database, site.id).from_seq == 0
        patrol(2)
        assert process_site(database, site.id).from_seq == 2  # resumed after session 1

        with database.writing() as db:
            for session_id, light in db.execute(
                    select(SessionResult.session_id, SessionResult.snapshot)).all():
                assert snapshots.is_current(light)
                db.execute(update(SessionResult)
                           .where(SessionResult.session_id == session_id)
                           .values(snapshot=_as_version(light, snapshots.VERSION - 1)))
        patrol(3)
        again = process_site(database, site.id)
        assert again.from_seq == 0 and again.replayed == 4
        with database.reading() as db:
            stored = db.scalars(select(SessionResult.snapshot)).all()
        assert len(stored) == 4 and all(snapshots.is_current(b) for b in stored)
