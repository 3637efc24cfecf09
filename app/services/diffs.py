"""Diffs between any two finished sessions, and ``changes?since=`` (CONTRACT.md "Diffs")."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from app.db import results, sessions
from app.db.models import SessionRecord, Site
from app.domain.diff import diff
from app.domain.map_update import MapParams, observed_places
from app.errors import FieldError, Problem, not_found
from app.services.documents import diff_doc

PROCESSED = ("processed",)


def finished_session(db: Session, site: Site, session_id: str, field: str) -> SessionRecord:
    record = sessions.get(db, site.id, session_id)
    if record is None:
        raise not_found(f"session {session_id!r} of site {site.id!r}")
    if record.status != "processed":
        raise Problem(
            409, "session-not-finished", "Session not finished",
            f"{field}: session {session_id!r} is {record.status}; a diff needs finished sessions",
            [FieldError(f"query.{field}", f"session is {record.status}")],
        )
    return record


def diff_between(db: Session, site: Site, before: SessionRecord, after: SessionRecord) -> dict[
    str, Any
]:
    """The diff document from the map after ``before`` to the map after ``after``."""
    a, b = results.snapshots_of(db, [before.id, after.id])
    if a is None or b is None:
        raise Problem(409, "session-not-finished", "Session not finished",
                      "the map of one of the sessions is being recomputed; retry shortly")
    observed = None
    # objects are only ever added, so `from` holds objects that `to` lacks exactly when it
    # holds one numbered after all of `to`'s (a diff backwards in time)
    if len(a) and int(a.number[-1]) >= b.next_number:
        # backwards in time: some objects of `from` did not exist yet after `to`; whether
        # `to` looked at their places decides between missing and unobserved
        full = results.snapshot(db, before.id, with_observers=True)
        if full is not None:
            observations = sessions.load_arrays(db, after).observations()
            observed = observed_places(full, observations, MapParams())
    return diff_doc(site.id, before, after,
                    diff(a, b, site.move_threshold, observed_in_to=observed))


def reference_before(db: Session, site_id: str, when: datetime) -> SessionRecord | None:
    """The last finished session that started before ``when``."""
    earlier = [s for s in sessions.in_time_order(db, site_id, PROCESSED) if s.started_at < when]
    return earlier[-1] if earlier else None


def first_after(db: Session, site_id: str, when: datetime) -> SessionRecord | None:
    """The first finished session that started after ``when``."""
    later = [s for s in sessions.in_time_order(db, site_id, PROCESSED) if s.started_at > when]
    return later[0] if later else None


def changes_since(db: Session, site: Site, when: datetime) -> dict[str, Any]:
    """Diff from the last finished session before ``when`` to the latest finished one."""
    finished = sessions.in_time_order(db, site.id, PROCESSED)
    if not finished:
        raise Problem(409, "no-sessions", "No finished session",
                      f"site {site.id!r} has no finished session yet")
    before = reference_before(db, site.id, when) or finished[0]
    doc = diff_between(db, site, before, finished[-1])
    doc["since"] = when.isoformat().replace("+00:00", "Z")
    return doc
