"""Alarms (CONTRACT.md "Alarms"): "the alarm fired — what happened?".

An alarm is answered by the diff from its reference session (the last finished session
that started before ``fired_at``) to the first session that starts after ``fired_at`` and
finishes. Both are looked up again when answering, since a late upload may change them.
The answer is that diff document with the changes ranked by surprise, the objects the
patrol did not check, and a summary text (``app.services.answers``).

Statuses (``app.db.alarms``): ``waiting`` → ``answered`` when its patrol finishes;
``waiting`` → ``unanswered`` (``alarm.unanswered``, once) when no patrol has finished
``alarm_answer_timeout_seconds`` after it fired and was recorded; an unanswered alarm is
still answered by a patrol that finishes later. An answered alarm is answered again
(``revised``, with a new ``alarm.answered``) when a late upload changes its answer.
"""

from __future__ import annotations

import hashlib
import logging
from datetime import UTC, datetime, timedelta
from typing import Any

import orjson
from sqlalchemy.orm import Session

from app.db import alarms, results, sessions, sites
from app.db.database import Database
from app.db.ids import utcnow
from app.db.models import Alarm, SessionRecord, Site
from app.domain.diff import diff
from app.domain.map_state import MapState
from app.errors import FieldError, Problem
from app.notify.events import EventSettings
from app.services import answers, events
from app.services.diffs import PROCESSED, last_before, next_after, reference_before
from app.services.documents import alarm_doc, diff_doc
from app.settings import Settings

log = logging.getLogger(__name__)


def fingerprint(request: dict[str, Any]) -> str:
    """SHA-256 of a request's fields (keys sorted, None left out, times as UTC instants),
    to tell a retry from a different request that reuses its idempotency key."""
    canonical = {k: v.astimezone(UTC) if isinstance(v, datetime) else v
                 for k, v in request.items() if v is not None}
    return hashlib.sha256(orjson.dumps(canonical, option=orjson.OPT_SORT_KEYS)).hexdigest()


def record(
    db: Session, site: Site, *, fired_at: datetime, source: str | None, kind: str | None,
    details: dict[str, Any] | None, idempotency_key: str | None,
    notify: EventSettings | None = None, request_hash: str | None = None,
    key_location: str = "header.idempotency-key",
) -> tuple[Alarm, bool]:
    """Store the alarm (or find the one with the same key) and emit ``patrol.requested``;
    answer it at once if its patrol is already in.

    A key seen before with the same ``request_hash`` returns that alarm (``False``: not
    created); with another one it is a 422 naming ``key_location``.
    """
    notify = notify or EventSettings()
    sites.serialise_writes(db, site.id)
    if idempotency_key:
        existing = alarms.by_idempotency_key(db, site.id, idempotency_key)
        if existing is not None:
            if (request_hash is not None and existing.request_hash is not None
                    and existing.request_hash != request_hash):
                raise Problem(
                    422, "idempotency-key-reused", "Idempotency key reused",
                    f"{key_location}: this key was used for a different alarm",
                    [FieldError(key_location, "key already used for another alarm",
                                "idempotency_key_reused")],
                )
            return existing, False
    reference = reference_before(db, site.id, fired_at)
    alarm = alarms.add(
        db, site_id=site.id, fired_at=fired_at, source=source, kind=kind, details=details,
        idempotency_key=idempotency_key,
        reference_session_id=reference.id if reference else None, request_hash=request_hash,
    )
    events.patrol_requested(db, notify, alarm, reference)
    answer_waiting(db, site.id, notify)
    return alarm, True


def answer_waiting(db: Session, site_id: str, notify: EventSettings | None = None) -> int:
    """Answer every open (waiting or unanswered) alarm of the site whose patrol has
    finished, and emit ``alarm.answered`` for each."""
    notify = notify or EventSettings()
    site = sites.get(db, site_id)
    if site is None:
        return 0
    answered = 0
    finished = sessions.in_time_order(db, site_id, PROCESSED)
    for alarm in alarms.open_for_site(db, site_id):
        found = _answer(db, site, alarm, finished, notify)
        if found is None:
            continue
        _settle(db, alarm, *found, notify)
        answered += 1
    db.flush()
    return answered


def revise_answered(db: Session, site_id: str, since: datetime,
                    notify: EventSettings | None = None) -> int:
    """Answer again the answered alarms whose patrol started at or after ``since`` (the
    maps from there on were just (re)computed) or was deleted: a late upload may have
    changed their reference, their patrol or the maps between (the answer is a function
    of the session log, like the map). Those whose answer changed get it, marked
    ``revised``, and a new ``alarm.answered``; one left without any patrol after it waits
    again. How many changed."""
    notify = notify or EventSettings()
    site = sites.get(db, site_id)
    if site is None:
        return 0
    revised = 0
    finished = sessions.in_time_order(db, site_id, PROCESSED)
    stored = sessions.in_time_order(db, site_id, ("queued", "processed"))
    for alarm in alarms.answered_since(db, site_id, since):
        found = _answer(db, site, alarm, finished, notify)
        if found is None:
            if next_after(stored, alarm.fired_at) is None:  # no patrol to come either
                alarm.status, alarm.answer, alarm.answered_at = alarms.WAITING, None, None
                alarm.answer_session_id = None
                revised += 1
            continue  # otherwise its patrol's map is being recomputed: a later write answers
        reference, patrol, answer = found
        if (patrol.id == alarm.answer_session_id
                and (reference.id if reference else None) == alarm.reference_session_id
                and _same(answer, alarm.answer)):
            continue
        answer["revised"] = True
        _settle(db, alarm, reference, patrol, answer, notify)
        revised += 1
    db.flush()
    return revised


def _same(answer: dict[str, Any], stored: dict[str, Any] | None) -> bool:
    """Whether two answers say the same (key order aside: PostgreSQL's JSONB sorts keys)."""
    if stored is None:
        return False
    mine = {k: v for k, v in answer.items() if k != "revised"}
    theirs = {k: v for k, v in stored.items() if k != "revised"}
    return bool(orjson.dumps(mine, option=orjson.OPT_SORT_KEYS)
                == orjson.dumps(theirs, option=orjson.OPT_SORT_KEYS))


def _answer(db: Session, site: Site, alarm: Alarm, finished: list[SessionRecord],
            notify: EventSettings
            ) -> tuple[SessionRecord | None, SessionRecord, dict[str, Any]] | None:
    """The alarm's reference and patrol among the ``finished`` sessions (in time order)
    and its answer, as the session log says now; None while no patrol after it has
    finished."""
    patrol = next_after(finished, alarm.fired_at)
    if patrol is None:
        return None
    reference = last_before(finished, alarm.fired_at)
    after = results.snapshot(db, patrol.id)
    if after is None:
        return None
    before = results.snapshot(db, reference.id) if reference else MapState.empty()
    before = before if before is not None else MapState.empty()
    d = diff(before, after, site.move_threshold)
    answer = diff_doc(site.id, reference or patrol, patrol, d)
    if reference is None:
        answer["from"] = None
    # the belief is the reference map as the diff read it (a row merged since is the
    # object it was merged into, ``diff``)
    answers.rank_answer(answer, answers.belief(db, reference, d.rows.before))
    answer["summary"] = answers.summary(answer, notify.zone, alarm.fired_at)
    return reference, patrol, answer


def _settle(db: Session, alarm: Alarm, reference: SessionRecord | None,
            patrol: SessionRecord, answer: dict[str, Any], notify: EventSettings) -> None:
    alarm.reference_session_id = reference.id if reference else None
    alarm.answer_session_id = patrol.id
    alarm.answer = answer
    alarm.status = alarms.ANSWERED
    alarm.answered_at = utcnow()
    events.alarm_answered(db, notify, alarm, reference, patrol)


def expire_unanswered(database: Database, settings: Settings,
                      now: datetime | None = None) -> int:
    """Mark the alarms still waiting ``alarm_answer_timeout_seconds`` after they fired
    (and were recorded: an alarm reported late still gives its patrol the full time)
    ``unanswered``, and emit ``alarm.unanswered`` once for each. A periodic task of the
    notification dispatcher (``app.runtime``); safe to run in several processes."""
    now = now or utcnow()
    cutoff = now - timedelta(seconds=settings.alarm_answer_timeout_seconds)
    notify = EventSettings.from_settings(settings)
    expired = 0
    with database.writing() as db:
        for alarm in alarms.overdue(db, cutoff):
            if not alarms.mark_unanswered(db, alarm, now):
                continue
            reference = sessions.get(db, alarm.site_id, alarm.reference_session_id or "")
            events.alarm_unanswered(db, notify, alarm, reference)
            expired += 1
    if expired:
        log.info("%d alarm(s) unanswered after %.0f s", expired,
                 settings.alarm_answer_timeout_seconds)
    return expired


def document(db: Session, alarm: Alarm) -> dict[str, Any]:
    ref = sessions.get(db, alarm.site_id, alarm.reference_session_id or "")
    ans = sessions.get(db, alarm.site_id, alarm.answer_session_id or "")
    return alarm_doc(alarm, ref, ans)
