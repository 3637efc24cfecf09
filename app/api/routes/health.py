"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from app.api.deps import DatabaseDep
from app.api.responses import JSON
from app.db.migrate import current_revision, head_revision
from app.errors import Problem

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="The process is alive")
def healthz() -> JSON:
    return JSON({"status": "ok"})


@router.get("/readyz", summary="The database answers and its schema is current")
def readyz(database: DatabaseDep) -> JSON:
    try:
        with database.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        current = current_revision(database.engine)
    except Exception as exc:
        raise Problem(503, "not-ready", "Not ready", f"database: {type(exc).__name__}") from exc
    head = head_revision(database.engine.url.render_as_string(hide_password=False))
    if current != head:
        raise Problem(503, "not-ready", "Not ready",
                      f"database schema at {current}, expected {head}: run objmap migrate")
    return JSON({"status": "ready", "schema": current})
