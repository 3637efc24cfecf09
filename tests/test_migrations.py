"""Migrations: upgrade from empty on SQLite and PostgreSQL, and no drift from the models."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from app.db.engine import make_engine
from app.db.migrate import head_revision, upgrade
from app.db.models import Base


def test_upgrade_from_empty_reaches_head_without_drift(database_url: str) -> None:
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with engine.connect() as conn:
            context = MigrationContext.configure(conn, opts={"compare_type": True})
            assert context.get_current_revision() == head_revision(database_url)
            drift = compare_metadata(context, Base.metadata)
        assert drift == [], f"models and migrations differ: {drift}"
        tables = set(inspect(engine).get_table_names())
        assert set(Base.metadata.tables) <= tables
    finally:
        engine.dispose()


def test_upgrade_is_idempotent(sqlite_url: str) -> None:
    upgrade(sqlite_url)
    upgrade(sqlite_url)


def test_upgrade_from_the_first_revision_keeps_the_data(database_url: str) -> None:
    """A database made by the first release gains the notification tables and keeps its
    sites and alarms (the new alarm column is empty)."""
    from sqlalchemy import text

    upgrade(database_url, "0001")
    engine = make_engine(database_url)
    try:
        with engine.begin() as conn:
            conn.execute(text(
                "INSERT INTO sites (id, name, move_threshold, created_at) "
                "VALUES ('home', 'Home', 0.3, '2026-12-01 08:00:00+00:00')"))
            conn.execute(text(
                "INSERT INTO alarms (id, site_id, fired_at, status, created_at) VALUES "
                "('a1', 'home', '2026-12-01 09:00:00+00:00', 'waiting', "
                "'2026-12-01 09:00:00+00:00')"))
        upgrade(database_url)
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT id, status, unanswered_at FROM alarms")).all()
            assert [tuple(r) for r in rows] == [("a1", "waiting", None)]
            assert conn.execute(text("SELECT count(*) FROM events")).scalar() == 0
    finally:
        engine.dispose()
