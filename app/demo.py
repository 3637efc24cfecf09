"""The demo site: simulated patrols of a small home, dated so that the last is today."""

from __future__ import annotations

import hashlib
import tempfile
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import orjson
from rich.console import Console
from rich.progress import Progress

from app.db import sessions, sites
from app.db.database import Database
from app.services import ingest
from app.settings import Settings
from app.simulator.scenario import demo_scenario
from app.worker import Worker

SITE = "demo"


def _parse(value: str) -> datetime:
    return datetime.fromisoformat(value.replace("Z", "+00:00"))


def redate(manifests: list[dict[str, Any]], now: datetime) -> list[dict[str, Any]]:
    """Shift whole days so that the last session started before ``now``, on its day."""
    last = _parse(manifests[-1]["started_at"])
    days = (now.date() - last.date()).days
    if last + timedelta(days=days) > now:
        days -= 1
    shift = timedelta(days=days)
    out = []
    for m in manifests:
        m = dict(m)
        old_day = _parse(m["started_at"]).date().isoformat()
        new_day = (_parse(m["started_at"]) + shift).date().isoformat()
        m["name"] = str(m.get("name", "")).replace(old_day, new_day)
        for key in ("started_at", "ended_at"):
            m[key] = (_parse(m[key]) + shift).isoformat().replace("+00:00", "Z")
        out.append(m)
    return out


def load_demo(settings: Settings, console: Console) -> list[str]:
    """Create and process the demo site once; return its session ids in time order."""
    database = Database.connect(settings.resolved_database_url)
    try:
        with database.writing() as db:
            site = sites.get(db, SITE) or sites.create(db, SITE, "Demo home",
                                                       settings.move_threshold)
            existing = sessions.in_time_order(db, SITE)
        if not existing:
            _upload(database, site, settings, console)
        worker = Worker(database, settings)
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("processing demo patrols", total=None)
            worker.recover()
            while worker.run_once():
                progress.advance(task)
        with database.reading() as db:
            return [s.id for s in sessions.in_time_order(db, SITE)]
    finally:
        database.dispose()


def _upload(database: Database, site: Any, settings: Settings, console: Console) -> None:
    manifests = redate(demo_scenario().manifests, datetime.now(UTC))
    with tempfile.TemporaryDirectory() as tmp, Progress(console=console) as progress:
        task = progress.add_task("simulated patrols", total=len(manifests))
        for i, manifest in enumerate(manifests):
            path = Path(tmp) / f"{i:03d}.json"
            raw = orjson.dumps(manifest)
            path.write_bytes(raw)
            staged = ingest.stage(path, "application/json", settings)
            ingest.store(database, site, staged, sha256=hashlib.sha256(raw).hexdigest(),
                         idempotency_key=None, settings=settings)
            progress.advance(task)
