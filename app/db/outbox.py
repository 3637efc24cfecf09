"""The transactional outbox: events and their deliveries, claimed and settled by the
dispatcher.

``emit`` runs inside the caller's transaction, so an event exists exactly when the change
that causes it was committed. A delivery is claimed with a lease (``locked_until``), sent
outside any transaction, then settled; a dispatcher killed in between leaves the lease to
expire and the delivery is sent again with the same event id (at least once).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Collection
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import event as orm_event
from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import Delivery, DeliveryAttempt, Event, Webhook
from app.notify.events import envelope

WEBHOOK, MQTT = "webhook", "mqtt"
PENDING, DELIVERED, FAILED = "pending", "delivered", "failed"


@dataclass(frozen=True)
class Due:
    """A claimed delivery with what its channel needs to send it."""

    id: str
    event_id: str
    site_id: str
    channel: str
    webhook_id: str | None
    attempts: int
    event_type: str
    payload: dict[str, Any]


_EMITTED = "objmap.outbox.emitted"
_listeners: list[Callable[[], None]] = []
_listeners_lock = threading.Lock()


def on_commit(callback: Callable[[], None]) -> Callable[[], None]:
    """Call ``callback`` after each commit in this process that made deliveries due (an
    event emitted, a delivery replayed), so that a dispatcher need not wait for its next
    poll. Returns the function that unregisters it."""
    with _listeners_lock:
        _listeners.append(callback)

    def remove() -> None:
        with _listeners_lock:
            if callback in _listeners:
                _listeners.remove(callback)
    return remove


def _due_on_commit(db: Session) -> None:
    db.info[_EMITTED] = True


@orm_event.listens_for(Session, "after_commit")
def _after_commit(db: Session) -> None:
    if db.info.pop(_EMITTED, False):
        with _listeners_lock:
            callbacks = list(_listeners)
        for callback in callbacks:
            callback()


@orm_event.listens_for(Session, "after_rollback")
def _after_rollback(db: Session) -> None:
    db.info.pop(_EMITTED, None)


def emit(db: Session, site_id: str, event_type: str, data: dict[str, Any], *,
         mqtt: bool) -> Event:
    """Write an event and one delivery per interested channel, in the caller's transaction."""
    now = utcnow()
    event = Event(id=f"msg_{new_id()}", site_id=site_id, type=event_type,
                  payload=envelope(event_type, data, now), created_at=now)
    db.add(event)
    targets: list[tuple[str, str | None]] = [
        (WEBHOOK, hook.id) for hook in db.scalars(
            select(Webhook).where(Webhook.site_id == site_id, Webhook.enabled)
        ) if hook.events is None or event_type in hook.events
    ]
    if mqtt:
        targets.append((MQTT, None))
    for channel, webhook_id in targets:
        db.add(Delivery(
            id=new_id(), event_id=event.id, site_id=site_id, channel=channel,
            webhook_id=webhook_id, status=PENDING, attempts=0, next_attempt_at=now,
            locked_by=None, locked_until=None, last_status_code=None, last_error=None,
            created_at=now, delivered_at=None,
        ))
    db.flush()
    if targets:
        _due_on_commit(db)
    return event


def claim_due(db: Session, channel: str, worker: str, lease: timedelta,
              limit: int = 20, skip_webhooks: Collection[str] = ()) -> list[Due]:
    """Lease up to ``limit`` due deliveries of a channel, oldest first, leaving those of
    the subscriptions in ``skip_webhooks`` (being sent to already).

    Deliveries of a disabled subscription are not due. On PostgreSQL ``SKIP LOCKED`` lets
    several dispatchers share the table; the lease keeps them apart after the commit.
    """
    now = utcnow()
    query = (
        select(Delivery, Event.type, Event.payload)
        .join(Event, Event.id == Delivery.event_id)
        .outerjoin(Webhook, Webhook.id == Delivery.webhook_id)
        .where(
            Delivery.status == PENDING, Delivery.channel == channel,
            Delivery.next_attempt_at <= now,
            or_(Delivery.locked_until.is_(None), Delivery.locked_until < now),
            or_(Delivery.webhook_id.is_(None), Webhook.enabled),
        )
        .order_by(Delivery.next_attempt_at, Delivery.created_at, Delivery.id)
        .limit(limit)
    )
    if skip_webhooks:
        query = query.where(or_(Delivery.webhook_id.is_(None),
                                Delivery.webhook_id.notin_(list(skip_webhooks))))
    if db.get_bind().dialect.name == "postgresql":
        query = query.with_for_update(skip_locked=True, of=Delivery)
    due: list[Due] = []
    for delivery, event_type, payload in db.execute(query):
        delivery.locked_by, delivery.locked_until = worker, now + lease
        due.append(Due(delivery.id, delivery.event_id, delivery.site_id, delivery.channel,
                       delivery.webhook_id, delivery.attempts, event_type, payload))
    db.flush()
    return due


def settle(db: Session, delivery_id: str, worker: str, *, delivered: bool,
           status_code: int | None, error: str | None, duration_ms: float,
           retry_at: datetime | None, disable_webhook: str | None = None) -> None:
    """Record an attempt: delivered, retried at ``retry_at``, or failed when it is None.

    Only the worker holding the lease settles; a late one (lease expired and taken over)
    still logs its attempt but leaves the delivery to its new holder.
    """
    now = utcnow()
    if db.scalar(select(Delivery.id).where(Delivery.id == delivery_id)) is None:
        return  # removed with its subscription while it was being sent
    db.add(DeliveryAttempt(id=new_id(), delivery_id=delivery_id, attempted_at=now,
                           status_code=status_code, error=error, duration_ms=duration_ms))
    values: dict[str, Any] = {
        "attempts": Delivery.attempts + 1, "last_status_code": status_code,
        "last_error": error, "locked_by": None, "locked_until": None,
    }
    if delivered:
        values.update(status=DELIVERED, delivered_at=now)
    elif retry_at is not None:
        values.update(next_attempt_at=retry_at)
    else:
        values.update(status=FAILED)
    db.execute(update(Delivery).where(
        Delivery.id == delivery_id, Delivery.status == PENDING,
        or_(Delivery.locked_by == worker, Delivery.locked_by.is_(None)),
    ).values(**values))
    if disable_webhook is not None:
        disable(db, disable_webhook, error or "disabled by the receiver")


def disable(db: Session, webhook_id: str, reason: str) -> None:
    """Stop a subscription (the receiver answered 410 Gone); its pending deliveries fail."""
    db.execute(update(Webhook).where(Webhook.id == webhook_id)
               .values(enabled=False, disabled_reason=reason))
    db.execute(update(Delivery).where(Delivery.webhook_id == webhook_id,
                                      Delivery.status == PENDING)
               .values(status=FAILED, last_error=reason))


def replay(db: Session, delivery_id: str) -> Delivery | None:
    """Send a delivery again from the start of the schedule, with the same event id."""
    delivery = db.get(Delivery, delivery_id)
    if delivery is None:
        return None
    delivery.status, delivery.next_attempt_at = PENDING, utcnow()
    delivery.locked_by = delivery.locked_until = None
    delivery.attempts = 0
    db.flush()
    _due_on_commit(db)
    return delivery


def release(db: Session, delivery_ids: list[str], worker: str) -> None:
    """Give back leases this worker holds but will not use (the deliveries stay due)."""
    if delivery_ids:
        db.execute(update(Delivery).where(Delivery.id.in_(delivery_ids),
                                          Delivery.locked_by == worker)
                   .values(locked_by=None, locked_until=None))


def release_leases(db: Session) -> int:
    """Free every lease (at the start of the only dispatcher of an SQLite database: the
    leases left are those of a process that died)."""
    result = db.execute(update(Delivery).where(Delivery.status == PENDING,
                                               Delivery.locked_until.is_not(None))
                        .values(locked_by=None, locked_until=None))
    return int(result.rowcount)  # type: ignore[attr-defined]


def retry_now(db: Session, channel: str) -> int:
    """Make a channel's pending deliveries due at once (its receiver is back: the MQTT
    broker reconnected), so an outage costs no longer than the reconnection instead of the
    rest of a backoff step. Leases stay as they are."""
    now = utcnow()
    result = db.execute(update(Delivery).where(
        Delivery.channel == channel, Delivery.status == PENDING,
        Delivery.next_attempt_at > now,
    ).values(next_attempt_at=now))
    made_due = int(result.rowcount)  # type: ignore[attr-defined]
    if made_due:
        _due_on_commit(db)  # wake this process's dispatcher instead of waiting for its poll
    return made_due


def pending_count(db: Session, channel: str | None = None) -> int:
    query = select(func.count()).select_from(Delivery).where(Delivery.status == PENDING)
    if channel is not None:
        query = query.where(Delivery.channel == channel)
    return int(db.scalar(query) or 0)


def for_webhook(db: Session, webhook_id: str, limit: int = 100) -> list[tuple[Delivery, Event]]:
    """A subscription's deliveries, newest first, with their events."""
    return [(d, e) for d, e in db.execute(
        select(Delivery, Event).join(Event, Event.id == Delivery.event_id)
        .where(Delivery.webhook_id == webhook_id)
        .order_by(Delivery.created_at.desc(), Delivery.id).limit(limit)
    )]


def attempts_of(db: Session, delivery_id: str) -> list[DeliveryAttempt]:
    return list(db.scalars(select(DeliveryAttempt).where(
        DeliveryAttempt.delivery_id == delivery_id).order_by(DeliveryAttempt.attempted_at)))


def events_of(db: Session, site_id: str, since: datetime | None = None,
              limit: int = 100) -> list[Event]:
    query = select(Event).where(Event.site_id == site_id)
    if since is not None:
        query = query.where(Event.created_at >= since)
    return list(db.scalars(query.order_by(Event.created_at.desc()).limit(limit)))
