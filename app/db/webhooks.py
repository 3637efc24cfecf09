"""Webhook subscriptions and their delivery logs (secrets are stored as given: encrypted
by the caller, ``app.notify.secrets``)."""

from __future__ import annotations

from collections import defaultdict
from datetime import datetime

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.db import outbox
from app.db.ids import new_id, utcnow
from app.db.models import Delivery, DeliveryAttempt, Event, Webhook


def create(db: Session, site_id: str, url: str, events: list[str] | None,
           encrypted_secret: str) -> Webhook:
    hook = Webhook(id=new_id(), site_id=site_id, url=url, events=events,
                   secret=encrypted_secret, previous_secret=None, previous_secret_until=None,
                   enabled=True, disabled_reason=None, created_at=utcnow())
    db.add(hook)
    db.flush()
    return hook


def get(db: Session, site_id: str, webhook_id: str) -> Webhook | None:
    """The site's subscription, or None (also for another site's)."""
    return db.scalar(select(Webhook).where(Webhook.id == webhook_id,
                                           Webhook.site_id == site_id))


def get_any(db: Session, webhook_id: str) -> Webhook | None:
    """A subscription by id whatever its site (for the channel, not for requests)."""
    return db.get(Webhook, webhook_id)


def any_secret(db: Session) -> str | None:
    """One stored (encrypted) secret, to check at start-up that the key still opens it."""
    return db.scalar(select(Webhook.secret).order_by(Webhook.created_at.desc()).limit(1))


def for_site(db: Session, site_id: str) -> list[Webhook]:
    return list(db.scalars(select(Webhook).where(Webhook.site_id == site_id)
                           .order_by(Webhook.created_at, Webhook.id)))


def remove(db: Session, site_id: str, webhook_id: str) -> bool:
    """Delete a subscription with its deliveries and their log."""
    if get(db, site_id, webhook_id) is None:
        return False
    deliveries = select(Delivery.id).where(Delivery.webhook_id == webhook_id)
    db.execute(delete(DeliveryAttempt).where(DeliveryAttempt.delivery_id.in_(deliveries)))
    db.execute(delete(Delivery).where(Delivery.webhook_id == webhook_id))
    db.execute(delete(Webhook).where(Webhook.id == webhook_id))
    return True


def rotate(db: Session, hook: Webhook, encrypted_secret: str,
           previous_until: datetime | None) -> Webhook:
    """A new current secret; the old one keeps signing until ``previous_until`` (None: not
    at all)."""
    hook.previous_secret = hook.secret if previous_until is not None else None
    hook.previous_secret_until = previous_until
    hook.secret = encrypted_secret
    db.flush()
    return hook


def deliveries(db: Session, webhook_id: str, limit: int
               ) -> list[tuple[Delivery, Event, list[DeliveryAttempt]]]:
    """The subscription's deliveries, newest first, each with its event and its attempts
    (oldest first)."""
    rows = outbox.for_webhook(db, webhook_id, limit)
    attempts: dict[str, list[DeliveryAttempt]] = defaultdict(list)
    ids = [d.id for d, _ in rows]
    if ids:
        for attempt in db.scalars(select(DeliveryAttempt)
                                  .where(DeliveryAttempt.delivery_id.in_(ids))
                                  .order_by(DeliveryAttempt.attempted_at, DeliveryAttempt.id)):
            attempts[attempt.delivery_id].append(attempt)
    return [(d, e, attempts[d.id]) for d, e in rows]


def delivery(db: Session, webhook_id: str, delivery_id: str
             ) -> tuple[Delivery, Event, list[DeliveryAttempt]] | None:
    row = db.execute(select(Delivery, Event).join(Event, Event.id == Delivery.event_id)
                     .where(Delivery.id == delivery_id, Delivery.webhook_id == webhook_id)
                     ).first()
    if row is None:
        return None
    return row[0], row[1], outbox.attempts_of(db, delivery_id)
