"""Webhook subscriptions (CONTRACT.md "Notifications"): subscribe, rotate, inspect, replay.

A subscription's URL passes the SSRF guard when it is made (and again at every delivery,
since DNS answers change). Its secret is shown once, here, and stored encrypted.
"""

from __future__ import annotations

from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session

from app.db import outbox
from app.db import webhooks as repo
from app.db.ids import utcnow
from app.db.models import Delivery, DeliveryAttempt, Event, Site, Webhook
from app.errors import FieldError, Problem, invalid, not_found
from app.notify import events
from app.notify.secrets import SecretBox, new_secret
from app.notify.ssrf import Guard, Refused
from app.services.documents import rfc3339
from app.settings import Settings


def check_events(names: list[str] | None) -> list[str] | None:
    """The event types asked for, once each in the order given; None means all."""
    if names is None:
        return None
    if not names:
        raise invalid([FieldError("body.events", "give at least one event type, or omit "
                                  "events for all of them", "empty")], "Invalid subscription")
    errors = [FieldError(f"body.events[{i}]", f"unknown event type {name!r}; known: "
                         f"{', '.join(events.TYPES)}", "event_type")
              for i, name in enumerate(names) if name not in events.TYPES]
    if errors:
        raise invalid(errors, "Invalid subscription")
    return list(dict.fromkeys(names))


def check_url(url: str, settings: Settings) -> str:
    """``url`` when the SSRF guard lets it be subscribed (it resolves the host: call it
    outside any write transaction), else a 422 naming ``body.url``."""
    try:
        Guard.from_settings(settings).check(url)
    except Refused as exc:
        raise invalid([FieldError("body.url", str(exc), "webhook_url")],
                      "Invalid subscription") from None
    return url


def check_subscription(url: str, names: list[str] | None, settings: Settings) -> list[str]:
    """The events a subscription to ``url`` asks for (all by default), once its event
    names and then its URL pass (422 naming the field). The URL's host is resolved: call
    it before the write transaction."""
    chosen = check_events(names)
    check_url(url, settings)
    return chosen


def subscribe(db: Session, site: Site, url: str, chosen: list[str],
              settings: Settings) -> tuple[Webhook, str]:
    """A new subscription and its secret (in clear: the caller shows it once); ``url``
    and ``chosen`` come from ``check_subscription``."""
    secret = new_secret()
    hook = repo.create(db, site.id, url, chosen, SecretBox.from_settings(settings)
                       .encrypt(secret))
    return hook, secret


def find(db: Session, site: Site, webhook_id: str) -> Webhook:
    hook = repo.get(db, site.id, webhook_id)
    if hook is None:
        raise not_found(f"webhook {webhook_id!r}")
    return hook


def rotate(db: Session, hook: Webhook, settings: Settings) -> str:
    """A new secret for the subscription; the old one signs beside it for the overlap."""
    overlap = settings.secret_rotation_overlap_seconds
    until = utcnow() + timedelta(seconds=overlap) if overlap > 0 else None
    secret = new_secret()
    repo.rotate(db, hook, SecretBox.from_settings(settings).encrypt(secret), until)
    return secret


def check_enable_url(url: str, settings: Settings) -> None:
    """A disabled subscription's URL passes the SSRF guard again before it is enabled,
    since the allow list may have changed (409 when it does not). It resolves the host:
    call it outside any write transaction."""
    try:
        Guard.from_settings(settings).check(url)
    except Refused as exc:
        raise Problem(409, "webhook-url-refused", "Subscription URL refused",
                      f"the subscription cannot be enabled: {exc}") from None


def enable(db: Session, hook: Webhook) -> Webhook:
    """Deliver to a subscription again after it was disabled (its receiver answered 410
    Gone and has been fixed); its URL has passed ``check_enable_url``. Deliveries that
    failed when it was disabled stay failed (replay them). Enabling an enabled
    subscription changes nothing."""
    hook.enabled, hook.disabled_reason = True, None
    db.flush()
    return hook


def replay(db: Session, hook: Webhook, delivery_id: str) -> dict[str, Any]:
    """Send a delivery again, with the same ``webhook-id``, from the start of the schedule."""
    found = repo.delivery(db, hook.id, delivery_id)
    if found is None:
        raise not_found(f"delivery {delivery_id!r}")
    if not hook.enabled:
        raise Problem(409, "webhook-disabled", "Subscription disabled",
                      f"the subscription is disabled ({hook.disabled_reason or 'no reason'}); "
                      "enable it again (POST .../enable) to receive deliveries")
    outbox.replay(db, delivery_id)
    delivery, event, attempts = found
    return delivery_doc(delivery, event, attempts)


def webhook_doc(hook: Webhook, secret: str | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "id": hook.id, "url": hook.url, "events": hook.events, "enabled": hook.enabled,
        "disabled_reason": hook.disabled_reason, "created_at": rfc3339(hook.created_at),
        "previous_secret_until": rfc3339(hook.previous_secret_until),
    }
    if secret is not None:
        doc["secret"] = secret
    return doc


def delivery_doc(delivery: Delivery, event: Event,
                 attempts: list[DeliveryAttempt]) -> dict[str, Any]:
    return {
        "id": delivery.id,
        "event": {"id": event.id, "type": event.type, "created_at": rfc3339(event.created_at)},
        "status": delivery.status,
        "attempts": delivery.attempts,
        "next_attempt_at": rfc3339(delivery.next_attempt_at)
        if delivery.status == outbox.PENDING else None,
        "last_status_code": delivery.last_status_code,
        "last_error": delivery.last_error,
        "created_at": rfc3339(delivery.created_at),
        "delivered_at": rfc3339(delivery.delivered_at),
        "log": [{"attempted_at": rfc3339(a.attempted_at), "status_code": a.status_code,
                 "error": a.error, "duration_ms": round(a.duration_ms, 1)} for a in attempts],
    }


def deliveries(db: Session, hook: Webhook, limit: int) -> list[dict[str, Any]]:
    return [delivery_doc(d, e, a) for d, e, a in repo.deliveries(db, hook.id, limit)]
