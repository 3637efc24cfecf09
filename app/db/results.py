"""Derived map results per session: snapshots, object history, movability history."""

from __future__ import annotations

import threading
from collections import OrderedDict
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import BindParameter, bindparam, delete, insert, select
from sqlalchemy.orm import Session

from app.db import snapshots
from app.db.ids import utcnow
from app.db.models import (
    MovabilityRecord,
    ObjectEvidence,
    ObjectRecord,
    ObjectSighting,
    ObjectStateRecord,
    SessionRecord,
    SessionResult,
)
from app.domain.map_state import STATE_NAMES, MapState, ObjectState
from app.domain.movability import ClassMovability


def seqs(db: Session, site_id: str) -> dict[str, int]:
    """session id → its position in the applied order, for every processed session."""
    rows = db.execute(
        select(SessionResult.session_id, SessionResult.seq).where(SessionResult.site_id == site_id)
    )
    return {sid: seq for sid, seq in rows}


_CACHE_SIZE = 32
_cache: OrderedDict[tuple[str, datetime], MapState] = OrderedDict()
_cache_lock = threading.Lock()


def version(db: Session, session_id: str) -> datetime | None:
    """When the session's result was written: a result row is immutable until replayed,
    so (session id, this time) names one map state for ever."""
    return db.scalar(
        select(SessionResult.processed_at).where(SessionResult.session_id == session_id)
    )


# The diff read path's statements, built once: building a select costs about as much as
# running it (~0.2 ms each on a small machine); the bound parameters vary per request.
_IDS: BindParameter[list[str]] = bindparam("ids", expanding=True)
_VERSIONS = select(SessionResult.session_id, SessionResult.processed_at).where(
    SessionResult.session_id.in_(_IDS))
_BLOBS = select(SessionResult.session_id, SessionResult.processed_at,
                SessionResult.snapshot).where(SessionResult.session_id.in_(_IDS))
_WITH_VERSIONS = (
    select(SessionRecord, SessionResult.processed_at)
    .outerjoin(SessionResult, SessionResult.session_id == SessionRecord.id)
    .where(SessionRecord.site_id == bindparam("site_id"), SessionRecord.id.in_(_IDS))
)


def snapshots_of(db: Session, session_ids: list[str],
                 versions: dict[str, datetime | None] | None = None) -> list[MapState | None]:
    """Light snapshots of several sessions: one query for their versions (unless the
    caller read them already, ``versions``), one for the blobs the cache does not hold."""
    if versions is None:
        versions = dict(db.execute(_VERSIONS, {"ids": session_ids}).all())
    stamps = {sid: stamp for sid, stamp in versions.items() if stamp is not None}
    found: dict[str, MapState] = {}
    with _cache_lock:
        for sid, stamp in stamps.items():
            cached = _cache.get((sid, stamp))
            if cached is not None:
                _cache.move_to_end((sid, stamp))
                found[sid] = cached
    missing = [sid for sid in stamps if sid not in found]
    if missing:
        rows = db.execute(_BLOBS, {"ids": missing}).all()
        with _cache_lock:
            for sid, stamp, blob in rows:
                found[sid] = _cache[(sid, stamp)] = snapshots.load(blob)
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
    return [found.get(sid) for sid in session_ids]


def sessions_with_versions(
    db: Session, site_id: str, session_ids: list[str]
) -> dict[str, tuple[SessionRecord, datetime | None]]:
    """The site's sessions of these ids, each with its result's version (``version``;
    None when it has no result), in one query."""
    rows = db.execute(_WITH_VERSIONS, {"site_id": site_id, "ids": session_ids})
    return {record.id: (record, stamp) for record, stamp in rows}


def resumable_snapshot(db: Session, session_id: str) -> MapState | None:
    """The full map after the session (observer sets included) for a replay to resume
    from; None when there is none or it was written by an older ``snapshots.VERSION``."""
    row = db.execute(
        select(SessionResult.snapshot, SessionResult.observers)
        .where(SessionResult.session_id == session_id)
    ).first()
    if row is None or not snapshots.is_current(row[0]):
        return None
    return snapshots.load(row[0], row[1])


def snapshot(db: Session, session_id: str, with_observers: bool = False) -> MapState | None:
    """The map after the session. The light form (no observer sets) is cached per process,
    keyed by the result's version, so repeated diffs and listings skip the blob."""
    if with_observers:
        row = db.execute(
            select(SessionResult.snapshot, SessionResult.observers)
            .where(SessionResult.session_id == session_id)
        ).first()
        return None if row is None else snapshots.load(row[0], row[1])
    stamp = version(db, session_id)
    if stamp is None:
        return None
    key = (session_id, stamp)
    with _cache_lock:
        cached = _cache.get(key)
        if cached is not None:
            _cache.move_to_end(key)
            return cached
    blob = db.scalar(select(SessionResult.snapshot).where(SessionResult.session_id == session_id))
    if blob is None:
        return None
    state = snapshots.load(blob)
    with _cache_lock:
        _cache[key] = state
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return state


def latest_session_id(db: Session, site_id: str) -> str | None:
    return db.scalar(
        select(SessionResult.session_id)
        .where(SessionResult.site_id == site_id)
        .order_by(SessionResult.seq.desc())
        .limit(1)
    )


def counts(db: Session, session_id: str) -> dict[str, Any] | None:
    return db.scalar(select(SessionResult.counts).where(SessionResult.session_id == session_id))


def delete_from(db: Session, site_id: str, session_ids: list[str]) -> None:
    """Forget everything derived from these sessions (they are about to be replayed)."""
    if not session_ids:
        return
    for table in (ObjectStateRecord, MovabilityRecord, ObjectEvidence, ObjectSighting,
                  SessionResult):
        db.execute(delete(table).where(table.session_id.in_(session_ids)))
    db.execute(delete(ObjectRecord).where(
        ObjectRecord.site_id == site_id, ObjectRecord.first_session_id.in_(session_ids)
    ))


def store(
    db: Session,
    *,
    site_id: str,
    session_id: str,
    seq: int,
    state: MapState,
    previous: MapState,
    detection_objects: np.ndarray,
    movability: list[ClassMovability],
    diff_counts: dict[str, Any],
) -> None:
    """Write the map after one session: snapshot, new objects, observed states, movability."""
    light, observers = snapshots.dump(state)
    db.execute(insert(SessionResult.__table__), [{
        "session_id": session_id, "site_id": site_id, "seq": seq, "snapshot": light,
        "observers": observers, "detection_objects": snapshots.dump_array(detection_objects),
        "counts": diff_counts, "processed_at": utcnow(),
    }])
    new_rows = np.flatnonzero(state.number >= previous.next_number)
    if new_rows.size:
        db.execute(insert(ObjectRecord.__table__), [
            {"site_id": site_id, "number": int(state.number[i]), "label": str(state.label[i]),
             "first_session_id": session_id}
            for i in new_rows.tolist()
        ])
    observed = np.flatnonzero(state.state != ObjectState.UNKNOWN)
    if observed.size:
        pos, size = state.position[observed].tolist(), state.size[observed].tolist()
        db.execute(insert(ObjectStateRecord.__table__), [
            {
                "session_id": session_id, "object_number": int(state.number[i]),
                "site_id": site_id, "state": STATE_NAMES[int(state.state[i])],
                "probability": float(state.probability[i]), "present": bool(state.present[i]),
                "moved": bool(state.moved[i]),
                "x": pos[k][0], "y": pos[k][1], "z": pos[k][2],
                "sx": size[k][0], "sy": size[k][1], "sz": size[k][2],
                "yaw": float(state.yaw[i]), "hits": int(state.hits[i]),
                "expected": int(state.expected[i]),
            }
            for k, i in enumerate(observed.tolist())
        ])
    if movability:
        db.execute(insert(MovabilityRecord.__table__), [
            {"session_id": session_id, "label": m.label, "site_id": site_id,
             "movability": m.movability, "objects": m.objects}
            for m in movability
        ])


def object_history(db: Session, site_id: str, number: int) -> list[tuple[str, ObjectStateRecord]]:
    """(session id, state row) for each session where the object was observed or created."""
    rows = db.execute(
        select(ObjectStateRecord.session_id, ObjectStateRecord)
        .where(ObjectStateRecord.site_id == site_id, ObjectStateRecord.object_number == number)
    ).all()
    return [(sid, rec) for sid, rec in rows]


def object_record(db: Session, site_id: str, number: int) -> ObjectRecord | None:
    return db.get(ObjectRecord, (site_id, number))


def movability_history(db: Session, site_id: str) -> list[tuple[SessionRecord, MovabilityRecord]]:
    rows = db.execute(
        select(SessionRecord, MovabilityRecord)
        .join(MovabilityRecord, MovabilityRecord.session_id == SessionRecord.id)
        .where(MovabilityRecord.site_id == site_id)
        .order_by(SessionRecord.started_at, SessionRecord.id, MovabilityRecord.label)
    ).all()
    return [(s, m) for s, m in rows]


def latest_movability(db: Session, session_id: str) -> list[MovabilityRecord]:
    return list(db.scalars(
        select(MovabilityRecord).where(MovabilityRecord.session_id == session_id)
        .order_by(MovabilityRecord.label)
    ))


def detection_objects(db: Session, session_id: str) -> np.ndarray | None:
    blob = db.scalar(
        select(SessionResult.detection_objects).where(SessionResult.session_id == session_id)
    )
    return None if blob is None else snapshots.load_array(blob)
