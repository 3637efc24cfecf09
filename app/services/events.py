"""The events the service emits, built from its documents and written to the outbox.

Each function runs inside the transaction of its cause (a processed session, a recorded
or answered alarm), so the event is committed exactly when the cause is.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.db import outbox
from app.db.models import Alarm, SessionRecord
from app.domain.map_state import MapState
from app.notify import events
from app.notify.events import EventSettings
from app.services import answers, evidence
from app.services.documents import alarm_doc, session_ref

CHANGE_TYPES = ("new", "missing", "moved")


def session_processed(db: Session, ctx: EventSettings, site_id: str, record: SessionRecord,
                      previous: SessionRecord | None, diff: dict[str, Any],
                      before: MapState | None = None) -> None:
    """``session.processed`` for every newly processed session, and ``changes.detected``
    when its diff against the previous session has new, missing or moved objects
    (ranked by surprise against ``before``, the previous map as the diff read it; its
    stored map when not given)."""
    counts = diff["counts"]
    links = _session_links(ctx, site_id, record, previous)
    base = {
        "site": site_id, "session": session_ref(record),
        "previous_session": session_ref(previous) if previous else None,
        "counts": counts, "links": links,
    }
    outbox.emit(db, site_id, events.SESSION_PROCESSED, base, mqtt=ctx.mqtt)
    if previous is not None and any(counts.get(t, 0) for t in CHANGE_TYPES):
        # most surprising first, so that a payload cut to size keeps what matters
        changes = answers.ranked([c for c in diff["changes"] if c["type"] in CHANGE_TYPES],
                                 answers.belief(db, previous, before))
        snapshot = snapshot_link(db, ctx, site_id, changes)
        links = {**links, "snapshot": snapshot} if snapshot else links
        outbox.emit(db, site_id, events.CHANGES_DETECTED,
                    {**base, "links": links, "changes": changes}, mqtt=ctx.mqtt)


def patrol_requested(db: Session, ctx: EventSettings, alarm: Alarm,
                     reference: SessionRecord | None) -> None:
    """An alarm was recorded: a robot integration may start a patrol."""
    outbox.emit(db, alarm.site_id, events.PATROL_REQUESTED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, None),
        "links": {"alarm": ctx.link(_alarm_path(alarm))},
    }, mqtt=ctx.mqtt)


def alarm_answered(db: Session, ctx: EventSettings, alarm: Alarm,
                   reference: SessionRecord | None, patrol: SessionRecord) -> None:
    links = {"alarm": ctx.link(_alarm_path(alarm))}
    changes = [c for c in (alarm.answer or {}).get("changes", []) if c["type"] in CHANGE_TYPES]
    snapshot = snapshot_link(db, ctx, alarm.site_id, changes)
    if snapshot:
        links["snapshot"] = snapshot
    outbox.emit(db, alarm.site_id, events.ALARM_ANSWERED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, patrol), "links": links,
    }, mqtt=ctx.mqtt)


MAX_TRIED = 5


def snapshot_link(db: Session, ctx: EventSettings, site_id: str,
                  changes: list[dict[str, Any]]) -> str | None:
    """The absolute link of the best snapshot of these (ranked) changes: the first of the
    first ``MAX_TRIED`` changes whose object has RGB evidence, ``after`` before
    ``before`` (the new place of a moved object, the last sight of a missing one).
    Checked against the stored evidence, so that an image entity never shows a 404, and
    signed (``app.notify.link_signing``), so that it opens without the API's token."""
    for change in changes[:MAX_TRIED]:
        links = change.get("evidence") or {}
        for key in ("after", "before"):
            path = links.get(key)
            if not isinstance(path, str) or "?session=" not in path:
                continue
            base, session_id = path.rsplit("?session=", 1)
            seq = evidence.session_seq(db, site_id, session_id)
            if seq is not None and evidence.best(db, site_id, int(change["object_id"]), seq):
                if ctx.signer is None:
                    return ctx.link(path)
                query = ctx.signer.query(site_id, change["object_id"], session_id)
                return f"{ctx.link(base)}?{query}"
    return None


def alarm_unanswered(db: Session, ctx: EventSettings, alarm: Alarm,
                     reference: SessionRecord | None) -> None:
    outbox.emit(db, alarm.site_id, events.ALARM_UNANSWERED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, None),
        "links": {"alarm": ctx.link(_alarm_path(alarm))},
    }, mqtt=ctx.mqtt)


def _alarm_path(alarm: Alarm) -> str:
    return f"/api/v1/sites/{alarm.site_id}/alarms/{alarm.id}"


def _session_links(ctx: EventSettings, site_id: str, record: SessionRecord,
                   previous: SessionRecord | None) -> dict[str, str]:
    site = f"/api/v1/sites/{site_id}"
    links = {"session": ctx.link(f"{site}/sessions/{record.id}")}
    if previous is not None:
        links["diff"] = ctx.link(f"{site}/diff?from={previous.id}&to={record.id}")
    return links
