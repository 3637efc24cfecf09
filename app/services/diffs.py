"""Diffs between any two finished sessions, and ``changes?since=`` (CONTRACT.md "Diffs")."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from app.db import results, sessions
from app.db.models import SessionRecord, Site
from app.domain.diff import Diff, diff
from app.domain.map_update import MapParams, observed_places
from app.errors import FieldError, Problem, not_found
from app.services.documents import diff_doc, diff_wire_doc
from app.services.plan import plan_svg, title_of

PROCESSED = ("processed",)


def _finished(record: SessionRecord | None, site: Site, session_id: str,
              field: str) -> SessionRecord:
    if record is None:
        raise not_found(f"session {session_id!r} of site {site.id!r}")
    if record.status != "processed":
        raise Problem(
            409, "session-not-finished", "Session not finished",
            f"{field}: session {session_id!r} is {record.status}; a diff needs finished sessions",
            [FieldError(f"query.{field}", f"session is {record.status}")],
        )
    return record


def finished_session(db: Session, site: Site, session_id: str, field: str) -> SessionRecord:
    return _finished(sessions.get(db, site.id, session_id), site, session_id, field)


@dataclass(frozen=True)
class Pair:
    """The two finished sessions of a diff, and their results' versions."""

    before: SessionRecord
    after: SessionRecord
    versions: dict[str, datetime | None]


def finished_pair(db: Session, site: Site, from_id: str, to_id: str) -> Pair:
    """``finished_session`` of ``from`` then ``to`` (same errors), and the versions of
    their results, in one query."""
    found = results.sessions_with_versions(db, site.id, [from_id, to_id])
    before = _finished(found.get(from_id, (None, None))[0], site, from_id, "from")
    after = _finished(found.get(to_id, (None, None))[0], site, to_id, "to")
    return Pair(before, after, {sid: stamp for sid, (_, stamp) in found.items()})


def diff_between(db: Session, site: Site, before: SessionRecord, after: SessionRecord, *,
                 versions: dict[str, datetime | None] | None = None,
                 wire: bool = False) -> dict[str, Any]:
    """The diff document from the map after ``before`` to the map after ``after``.

    ``versions`` are the results' versions when the caller read them (``finished_pair``).
    With ``wire``, the document is for an orjson response: its ``changes`` are already
    JSON (``documents.diff_wire_doc``), the same bytes orjson would write for them.
    """
    d = _diff(db, site, before, after, versions)
    return (diff_wire_doc if wire else diff_doc)(site.id, before, after, d)


def plan_between(db: Session, site: Site, before: SessionRecord, after: SessionRecord, *,
                 versions: dict[str, datetime | None] | None = None) -> str:
    """``diff_between`` as a picture (``app.services.plan``), with ``after``'s path."""
    d = _diff(db, site, before, after, versions)
    path = sessions.frame_positions(db, after.id)
    return plan_svg(d.rows, title=title_of(site.id, before.name, after.name), path=path)


def _diff(db: Session, site: Site, before: SessionRecord, after: SessionRecord,
          versions: dict[str, datetime | None] | None) -> Diff:
    a, b = results.snapshots_of(db, [before.id, after.id], versions)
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
    return diff(a, b, site.move_threshold, observed_in_to=observed)


def reference_before(db: Session, site_id: str, when: datetime) -> SessionRecord | None:
    """The last finished session that started before ``when``."""
    return last_before(sessions.in_time_order(db, site_id, PROCESSED), when)


def last_before(ordered: list[SessionRecord], when: datetime) -> SessionRecord | None:
    """Of sessions in time order, the last that started before ``when``."""
    earlier = [s for s in ordered if s.started_at < when]
    return earlier[-1] if earlier else None


def next_after(ordered: list[SessionRecord], when: datetime) -> SessionRecord | None:
    """Of sessions in time order, the first that started after ``when``."""
    return next((s for s in ordered if s.started_at > when), None)


def since_pair(db: Session, site: Site, when: datetime) -> tuple[SessionRecord, SessionRecord]:
    """``changes?since=``'s sessions: the last finished one before ``when`` (the first
    when there is none) and the latest finished one."""
    finished = sessions.in_time_order(db, site.id, PROCESSED)
    if not finished:
        raise Problem(409, "no-sessions", "No finished session",
                      f"site {site.id!r} has no finished session yet")
    return last_before(finished, when) or finished[0], finished[-1]


def changes_since(db: Session, site: Site, when: datetime, *,
                  wire: bool = False) -> dict[str, Any]:
    """Diff from the last finished session before ``when`` to the latest finished one
    (``wire``: as ``diff_between``)."""
    before, after = since_pair(db, site, when)
    doc = diff_between(db, site, before, after, wire=wire)
    doc["since"] = when.isoformat().replace("+00:00", "Z")
    return doc
