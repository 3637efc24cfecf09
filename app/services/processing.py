"""Bring a site's map up to date with its session log (DESIGN.md principle 1).

The sessions of a site are applied in ``started_at`` order. The worker finds the first
position where the stored results no longer match the log (a new session, or one that
arrived late and belongs earlier), restarts from the map stored before it, and recomputes
every session from there. The core is pure, so the same log always gives the same map.
Results are written in chunks of whole sessions, each chunk one transaction: a crash
loses at most the chunk in flight, never half a session.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from app.blobs import BlobStore
from app.db import jobs, results, sessions, sightings, sites
from app.db.database import Database
from app.db.models import SessionRecord
from app.domain.appearance import Sighting
from app.domain.diff import diff
from app.domain.geometric_objects import is_listed
from app.domain.map_state import MapState
from app.domain.map_update import MapParams, SessionUpdate, apply_session
from app.domain.movability import ClassMovability, movability
from app.notify.events import EventSettings
from app.services import alarms, events, evidence
from app.services.documents import diff_doc
from app.services.geometry import GeometryRunner
from app.services.perceive import load_grids
from app.session_arrays import SessionArrays

log = logging.getLogger(__name__)

Progress = Callable[[float], None]
# the result a finished job carries, from what the run has done when its session is stored
JobResult = Callable[["Outcome"], dict[str, Any]]
CHUNK_SESSIONS = 16


@dataclass(frozen=True)
class Outcome:
    """What one run did: how many sessions it recomputed, which failed, and where it began."""

    replayed: int
    failed: list[str]
    from_seq: int
    geometry: dict[str, dict[str, Any]] = field(default_factory=dict)


def _first_stale(order: list[SessionRecord], done: dict[str, int]) -> int:
    for i, record in enumerate(order):
        if done.get(record.id) != i:
            return i
    return len(order)


@dataclass(frozen=True)
class _Applied:
    seq: int
    record: SessionRecord
    previous: SessionRecord | None
    before: MapState
    after: MapState
    detection_objects: np.ndarray
    movability: list[ClassMovability]
    evidence: evidence.SessionEvidence
    sightings: tuple[Sighting, ...]


def process_site(
    database: Database,
    site_id: str,
    params: MapParams | None = None,
    progress: Progress | None = None,
    notify: EventSettings | None = None,
    blobs: BlobStore | None = None,
    geometry: GeometryRunner | None = None,
    job_result: JobResult | None = None,
) -> Outcome:
    """Recompute the site's map from the first stale session on. Caller holds the site lock.

    Sessions whose job finishes here emit ``session.processed`` (and ``changes.detected``);
    sessions only recomputed after a late upload do not emit again. With ``blobs``, the
    depth grids that the perceive step stored (app.services.perceive) make the update's
    visibility occlusion-aware. With ``geometry``, reconstructed sessions get the
    geometric step (app.services.geometry): class-agnostic changes, labelled ``unknown``.
    A job ends in the transaction that stores its session, with ``job_result`` of the run
    so far: a client never sees it succeeded without its result.
    """
    params = params or MapParams()
    notify = notify or EventSettings()
    with database.reading() as db:
        site = sites.get(db, site_id)
        move_threshold = site.move_threshold if site else 0.3
        order = sessions.in_time_order(db, site_id, statuses=("queued", "processed"))
        done = results.seqs(db, site_id)
        k = _first_stale(order, done)
        state = MapState.empty()
        if k > 0:
            loaded = results.resumable_snapshot(db, order[k - 1].id)
            state = loaded if loaded is not None else MapState.empty()
            k = k if loaded is not None else 0

    kept = {s.id for s in order[:k]}
    dropped = [sid for sid in done if sid not in kept]
    with database.writing() as db:
        results.delete_from(db, site_id, dropped)
        # a session without its map is not processed: queued again until it is rewritten,
        # so a crash before that leaves no `processed` session without results
        sessions.set_status(db, [s.id for s in order[k:] if s.id in done], "queued")

    todo = order[k:]
    if geometry is not None:
        geometry.load(order, k)
    failed: list[str] = []
    pending: list[_Applied] = []
    seq = k

    def so_far() -> Outcome:
        return Outcome(replayed=seq - k, failed=list(failed), from_seq=k,
                       geometry=dict(geometry.summaries) if geometry is not None else {})

    def write() -> None:
        result = job_result(so_far()) if job_result is not None else None
        _write(database, site_id, pending, move_threshold, notify, result)
    previous = order[k - 1] if k > 0 else None
    for n, record in enumerate(todo):
        with database.reading() as db:
            arrays = sessions.load_arrays(db, record)
        try:
            update = _map_update(database, blobs, record.id, arrays, state, params)
            after = _with_geometry(geometry, order, k + n, state, update.state)
        except Exception as exc:  # a bad session must not block its site forever
            log.exception("session %s failed", record.id)
            if geometry is not None:
                geometry.failed(record.id)
            fail_session(database, site_id, record.id, f"{type(exc).__name__}: {exc}")
            failed.append(record.id)
            continue
        # attribute every stored detection (2D-only ones have none)
        attributed = np.zeros(arrays.n_detections, np.int64)
        attributed[~np.isnan(arrays.det_center[:, 0])] = update.detection_object
        pending.append(_Applied(
            seq, record, previous, state, after, attributed, _movability(after),
            evidence.of_session(arrays, attributed),
            geometry.sightings_of(record.id) if geometry is not None else (),
        ))
        seq += 1
        state, previous = after, record
        if len(pending) >= CHUNK_SESSIONS:
            write()
            pending = []
        if progress is not None:
            progress((n + 1) / len(todo))
    if pending:
        write()
    if not todo:  # nothing recomputed, but a deleted session may have answered an alarm
        with database.writing() as db:
            sites.serialise_writes(db, site_id)
            alarms.revise_answered(db, site_id, datetime.max.replace(tzinfo=UTC), notify)
    return so_far()


def _map_update(database: Database, blobs: BlobStore | None, session_id: str,
                arrays: SessionArrays, state: MapState, params: MapParams) -> SessionUpdate:
    """The session's map update, with its depth grids when ``blobs`` is given: they are
    loaded for it alone and freed before the geometric step (within the perceive step's
    budget, ``OBJMAP_DEPTH_GRID_BUDGET_MB``)."""
    grids = load_grids(database, blobs, session_id) if blobs is not None else None
    return apply_session(state, arrays.observations(grids), params)


def _with_geometry(geometry: GeometryRunner | None, order: list[SessionRecord], i: int,
                   before: MapState, after: MapState) -> MapState:
    """``after`` with the geometric evidence of ``order[i]``, when it has some. A failure
    of the geometric step is a warning of the session, not a failure of it."""
    if geometry is None:
        return after
    try:
        return geometry.apply(order, i, before, after)
    except Exception as exc:
        log.exception("geometric step of session %s failed", order[i].id)
        geometry.failed(order[i].id)
        geometry.summaries[order[i].id] = {
            "warnings": [f"geometric step failed ({type(exc).__name__}: {exc}); "
                         "no geometric changes"]}
        return after


def _movability(state: MapState) -> list[ClassMovability]:
    """Seed 003 eq. 6 over the map's objects (latent geometry is not an object yet, and an
    object merged into another is that one)."""
    real = is_listed(state)
    return movability(state.label[real], state.probability[real])


def fail_session(database: Database, site_id: str, session_id: str, error: str) -> None:
    """The session failed (and its job): it stays out of the map, its site goes on."""
    with database.writing() as db:
        sessions.set_status(db, [session_id], "failed", error)
        failed_jobs = [j.id for j in jobs.open_for_site(db, site_id) if j.session_id == session_id]
        jobs.finish(db, failed_jobs, jobs.FAILED, error=error)


def _write(
    database: Database, site_id: str, pending: list[_Applied], move_threshold: float,
    notify: EventSettings, result: dict[str, Any] | None,
) -> None:
    """Store whole sessions, answer alarms, finish their jobs and write their events, in
    one transaction."""
    ids = {p.record.id for p in pending}
    with database.writing() as db:
        # alarms are recorded under the same lock: one committed while this transaction
        # was open would otherwise be seen neither here nor by its own answer_waiting
        sites.serialise_writes(db, site_id)
        open_jobs = [j for j in jobs.open_for_site(db, site_id) if j.session_id in ids]
        first_time = {j.session_id for j in open_jobs}
        for p in pending:
            d = diff(p.before, p.after, move_threshold)
            results.store(
                db, site_id=site_id, session_id=p.record.id, seq=p.seq, state=p.after,
                previous=p.before, detection_objects=p.detection_objects,
                movability=p.movability, diff_counts=d.counts,
            )
            evidence.store(db, site_id, p.record.id, p.seq, p.evidence)
            sightings.replace(db, site_id, p.record.id, p.seq, p.sightings)
            if p.record.id in first_time:
                doc = diff_doc(site_id, p.previous or p.record, p.record, d)
                events.session_processed(db, notify, site_id, p.record, p.previous, doc,
                                         d.rows.before)
        sessions.set_status(db, list(ids), "processed")
        alarms.revise_answered(db, site_id, min(p.record.started_at for p in pending), notify)
        alarms.answer_waiting(db, site_id, notify)
        jobs.finish(db, [j.id for j in open_jobs], jobs.SUCCEEDED, result=result)
