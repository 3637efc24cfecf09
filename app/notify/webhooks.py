"""The webhook channel: signed POSTs of the outbox's events to subscriptions.

Each delivery is signed per the Standard Webhooks specification (``webhook-id`` is the
event's id, the same on every retry; ``webhook-timestamp`` the attempt's time;
``webhook-signature`` one ``v1,`` signature per secret in force, the previous secret's
too while a rotation's overlap lasts) and sent through the SSRF guard. How the answer
counts:

- 2xx: delivered;
- 410 Gone: the subscription is disabled;
- 429 and 503: retried, no sooner than the receiver's ``Retry-After`` (seconds or an
  HTTP date, at most a day);
- 3xx: a failure (redirects are never followed), retried like any other status;
- other statuses, timeouts and network errors: retried on the schedule;
- a target the guard refuses: failed at once (it will not become allowed by waiting).

The texts recorded for an attempt are short and are never the receiver's body.
"""

from __future__ import annotations

import email.utils
import logging
import math
import ssl
from dataclasses import dataclass
from datetime import UTC, datetime

import httpcore
import orjson
from standardwebhooks import Webhook as Signer

from app import __version__
from app.db import webhooks as webhook_repo
from app.db.database import Database
from app.db.ids import utcnow
from app.db.outbox import WEBHOOK, Due
from app.notify.channel import Outcome
from app.notify.secrets import SecretBox, SecretKeyError
from app.notify.ssrf import Guard, Refused, Unresolvable, describe_error
from app.settings import Settings

log = logging.getLogger(__name__)

MAX_RETRY_AFTER_SECONDS = 86_400.0
USER_AGENT = f"objmap-webhooks/{__version__}"


@dataclass(frozen=True)
class Subscription:
    """What sending needs of a webhook: where, and the secrets in force (decrypted)."""

    url: str
    secrets: tuple[str, ...]


def signature_headers(event_id: str, body: bytes, secrets: tuple[str, ...],
                      at: datetime) -> dict[str, str]:
    """The three Standard Webhooks headers; one signature per secret, space-separated.

    The body goes to the library as text: its ``sign`` takes ``str`` (1.0 formats what it
    is given into the signed string, so bytes would sign ``b'...'``); a JSON body is UTF-8,
    so the signed bytes are the body's."""
    text = body.decode("utf-8")
    signatures = " ".join(Signer(s).sign(event_id, at, text) for s in secrets)
    return {
        "webhook-id": event_id,
        "webhook-timestamp": str(math.floor(at.timestamp())),
        "webhook-signature": signatures,
    }


def retry_after(value: str | None, now: datetime) -> float | None:
    """``Retry-After`` in seconds from ``now`` (delay-seconds or an HTTP date), capped at a
    day; None when absent or unreadable."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=UTC)
        seconds = (when - now).total_seconds()
    if not math.isfinite(seconds):
        return None
    return min(max(seconds, 0.0), MAX_RETRY_AFTER_SECONDS)


def outcome_of(status: int, headers: dict[str, str], now: datetime) -> Outcome:
    """How an HTTP answer counts (see the module's docstring)."""
    if 200 <= status < 300:
        return Outcome(True, status_code=status)
    if status == 410:
        return Outcome(False, status_code=status, disable=True,
                       error="HTTP 410 Gone: the receiver asked to stop; subscription disabled")
    if status in (429, 503):
        return Outcome(False, status_code=status, error=f"HTTP {status}",
                       retry_after=retry_after(headers.get("retry-after"), now))
    if 300 <= status < 400:
        return Outcome(False, status_code=status,
                       error=f"HTTP {status}: a redirect, not followed")
    return Outcome(False, status_code=status, error=f"HTTP {status}")


class WebhookChannel:
    """The ``Channel`` of webhook subscriptions."""

    name = WEBHOOK
    retries_forever = False
    concurrent = True

    def __init__(self, database: Database, settings: Settings, *, guard: Guard | None = None,
                 ssl_context: ssl.SSLContext | None = None) -> None:
        self.database = database
        self.timeout = settings.webhook_timeout_seconds
        self.guard = guard or Guard.from_settings(settings)
        self.box = SecretBox.from_settings(settings)
        self.ssl_context = ssl_context

    def __repr__(self) -> str:
        return f"WebhookChannel(timeout={self.timeout:g})"

    def start(self) -> None:
        """Say now, not at the first delivery, if the stored secrets cannot be decrypted."""
        with self.database.reading() as db:
            sample = webhook_repo.any_secret(db)
        if sample is not None:
            try:
                self.box.decrypt(sample)
            except SecretKeyError as exc:
                log.error("webhook deliveries will fail: %s", exc)

    def stop(self) -> None:
        pass

    def subscription(self, webhook_id: str | None, now: datetime) -> Subscription | None:
        if webhook_id is None:
            return None
        with self.database.reading() as db:
            hook = webhook_repo.get_any(db, webhook_id)
        if hook is None or not hook.enabled:
            return None
        secrets = [self.box.decrypt(hook.secret)]
        if (hook.previous_secret is not None and hook.previous_secret_until is not None
                and hook.previous_secret_until > now):
            secrets.append(self.box.decrypt(hook.previous_secret))
        return Subscription(hook.url, tuple(secrets))

    def send(self, due: Due) -> Outcome:
        now = utcnow()
        try:
            target = self.subscription(due.webhook_id, now)
        except SecretKeyError as exc:
            log.error("webhook %s: %s", due.webhook_id, exc)
            return Outcome(False, error="the subscription's secret cannot be decrypted "
                                        "(the server's OBJMAP_SECRET_KEY changed?)")
        if target is None:
            return Outcome(False, permanent=True,
                           error="the subscription was removed or disabled")
        try:
            checked = self.guard.check(target.url)
        except Unresolvable as exc:
            return Outcome(False, error=str(exc))
        except Refused as exc:
            return Outcome(False, permanent=True, error=str(exc))
        body = orjson.dumps(due.payload)
        headers = {
            "content-type": "application/json",
            "user-agent": USER_AGENT,
            **signature_headers(due.event_id, body, target.secrets, now),
        }
        try:
            answer = self.guard.post(checked, body, headers, self.timeout, self.ssl_context)
        except (httpcore.UnsupportedProtocol, httpcore.LocalProtocolError) as exc:
            return Outcome(False, permanent=True, error=describe_error(exc, self.timeout))
        except (httpcore.TimeoutException, httpcore.NetworkError,
                httpcore.ProtocolError) as exc:
            return Outcome(False, error=describe_error(exc, self.timeout))
        outcome = outcome_of(answer.status, answer.headers, utcnow())
        if not outcome.delivered:
            log.info("webhook %s, event %s: %s", due.webhook_id, due.event_id, outcome.error)
        return outcome
