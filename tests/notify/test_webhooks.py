"""The webhook channel against a real receiver on loopback, on SQLite and PostgreSQL.

Every delivery the receiver gets is verified with the ``standardwebhooks`` package.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from datetime import datetime, timedelta
from email.utils import format_datetime

import pytest
from cryptography.fernet import Fernet
from sqlalchemy import text
from standardwebhooks import Webhook as Verifier
from standardwebhooks.webhooks import WebhookVerificationError

from app.db import outbox
from app.db import webhooks as webhook_repo
from app.db.ids import utcnow
from app.db.models import Webhook
from app.notify import events
from app.notify import webhooks as channel
from app.notify.secrets import SecretBox, new_secret
from app.notify.ssrf import Guard
from app.notify.webhooks import outcome_of, retry_after
from app.services import webhooks as webhook_service
from tests.notify.receiver import BODY_MARKER, Reply, receiving
from tests.notify.webhook_env import SCHEDULE, Env, backend, env, run_until, verify

__all__ = ["backend", "env"]  # the fixtures


def test_deliveries_are_signed_per_standard_webhooks(env: Env) -> None:
    hook_id, secret = env.subscribe()
    _, alarm_secret = env.subscribe(env.receiver.url("/alarms"),
                                              [events.ALARM_ANSWERED])
    sent = [env.emit(events.SESSION_PROCESSED, {"site": "home", "session": {"id": "s1"}}),
            env.emit(events.ALARM_ANSWERED, {"site": "home", "alarm": {"id": "a1"}}),
            env.emit(events.CHANGES_DETECTED, {"site": "home", "changes": []})]
    assert env.dispatcher().run_once() == 4

    got = env.receiver.wait_for(3, "/hook")
    assert [r.headers["webhook-id"] for r in got] == sent
    for request in got:
        assert request.method == "POST"
        assert request.headers["content-type"] == "application/json"
        assert request.headers["user-agent"].startswith("objmap")
        assert request.headers["host"] == f"127.0.0.1:{env.receiver.port}"
        payload = verify(secret, request)
        assert payload == env.payload(request.headers["webhook-id"])
        assert set(payload) == {"type", "timestamp", "data"}
        assert abs(int(request.headers["webhook-timestamp"]) - time.time()) < 60
        with pytest.raises(WebhookVerificationError):
            verify(alarm_secret, request)  # another subscription's secret does not verify
    [alarm] = env.receiver.wait_for(1, "/alarms")
    assert alarm.headers["webhook-id"] == sent[1]
    assert verify(alarm_secret, alarm)["type"] == events.ALARM_ANSWERED

    for event_id in sent:
        delivery = env.delivery(event_id, hook_id)
        assert (delivery.status, delivery.attempts, delivery.last_status_code) == (
            outbox.DELIVERED, 1, 200)
        assert [a.status_code for a in env.attempts(event_id, hook_id)] == [200]
    assert env.hook(hook_id).enabled


def test_retries_keep_the_webhook_id_and_follow_the_schedule(env: Env) -> None:
    _, secret = env.subscribe()
    env.receiver.script("/hook", Reply(500), Reply(502), Reply(404), Reply(200))
    event_id = env.emit()
    dispatcher = env.dispatcher()
    run_until(dispatcher, lambda: env.delivery(event_id).status == outbox.DELIVERED)

    got = env.receiver.wait_for(4)
    assert {r.headers["webhook-id"] for r in got} == {event_id}
    for request in got:  # each attempt is signed again, with its own timestamp
        assert verify(secret, request) == env.payload(event_id)
    gaps = [b.at - a.at for a, b in itertools.pairwise(got)]
    for gap, step in zip(gaps, SCHEDULE, strict=True):
        assert gap >= 0.8 * step - 0.005, (gaps, SCHEDULE)  # the schedule, less its jitter
    assert gaps[2] > gaps[0]  # and it backs off
    log = env.attempts(event_id)
    assert [a.status_code for a in log] == [500, 502, 404, 200]
    assert [a.error for a in log[:3]] == ["HTTP 500", "HTTP 502", "HTTP 404"]
    assert env.delivery(event_id).attempts == 4


def test_a_delivery_fails_when_the_schedule_is_used_up(env: Env) -> None:
    env.subscribe()
    env.receiver.default = Reply(500)
    event_id = env.emit()
    dispatcher = env.dispatcher()
    run_until(dispatcher, lambda: env.delivery(event_id).status == outbox.FAILED)
    time.sleep(0.3)
    dispatcher.run_once()
    assert len(env.receiver.requests) == len(SCHEDULE) + 1
    assert env.delivery(event_id).attempts == len(SCHEDULE) + 1


def test_retry_after_is_honoured_on_429_and_503(env: Env) -> None:
    _, secret = env.subscribe()
    later = utcnow() + timedelta(seconds=30)
    env.receiver.script("/hook", Reply(429, {"Retry-After": "1"}),
                        Reply(503, {"Retry-After": format_datetime(later, usegmt=True)}))
    event_id = env.emit()
    dispatcher = env.dispatcher()

    before = utcnow()
    dispatcher.run_once()
    delivery = env.delivery(event_id)
    assert delivery.status == outbox.PENDING and delivery.last_status_code == 429
    # a second (delay-seconds), not the schedule's 40 ms
    assert delivery.next_attempt_at >= before + timedelta(seconds=1)
    dispatcher.run_once()
    assert len(env.receiver.requests) == 1  # not due yet
    run_until(dispatcher, lambda: len(env.receiver.requests) == 2, timeout=5)
    first, second = env.receiver.requests
    assert second.at - first.at >= 0.95
    # an HTTP date: no sooner than that time (it has whole seconds)
    delivery = env.delivery(event_id)
    assert delivery.last_status_code == 503
    assert delivery.next_attempt_at >= later - timedelta(seconds=1)
    dispatcher.run_once()
    assert len(env.receiver.requests) == 2
    assert {r.headers["webhook-id"] for r in env.receiver.requests} == {event_id}
    for request in env.receiver.requests:
        verify(secret, request)


def test_retry_after_forms() -> None:
    now = utcnow()
    assert retry_after("120", now) == 120.0
    assert retry_after(" 1.5 ", now) == 1.5
    assert retry_after(format_datetime(now + timedelta(seconds=30), usegmt=True),
                       now) == pytest.approx(30, abs=1)
    assert retry_after(format_datetime(now - timedelta(hours=1), usegmt=True), now) == 0.0
    assert retry_after("10000000", now) == 86_400.0  # at most a day
    for unreadable in (None, "", "soon", "nan", "inf"):
        assert retry_after(unreadable, now) is None
    assert outcome_of(204, {}, now).delivered
    assert outcome_of(503, {"retry-after": "7"}, now).retry_after == 7.0
    assert outcome_of(500, {"retry-after": "7"}, now).retry_after is None
    assert outcome_of(410, {}, now).disable
    redirect = outcome_of(301, {"location": "http://169.254.169.254/"}, now)
    assert not redirect.delivered and not redirect.permanent
    assert "169.254" not in (redirect.error or "")


def test_redirects_are_failures_and_never_followed(env: Env) -> None:
    _, secret = env.subscribe()
    env.receiver.script(
        "/hook",
        Reply(302, {"Location": "http://169.254.169.254/latest/meta-data/"}),
        Reply(307, {"Location": env.receiver.url("/other")}),
        Reply(308, {"Location": "/other"}),
    )
    event_id = env.emit()
    dispatcher = env.dispatcher()
    run_until(dispatcher, lambda: env.delivery(event_id).status == outbox.DELIVERED)

    assert [r.path for r in env.receiver.requests] == ["/hook"] * 4  # /other: never
    assert env.receiver.to("/other") == []
    log = env.attempts(event_id)
    assert [a.status_code for a in log] == [302, 307, 308, 200]
    for attempt in log[:3]:
        assert attempt.error is not None and "redirect, not followed" in attempt.error
        assert "169.254" not in attempt.error and "/other" not in attempt.error
    for request in env.receiver.requests:
        verify(secret, request)


def test_410_gone_disables_the_subscription(env: Env) -> None:
    hook_id, _ = env.subscribe()
    other_id, _ = env.subscribe(env.receiver.url("/other"))
    env.receiver.script("/hook", Reply(410))
    first, second = env.emit(), env.emit()
    env.dispatcher().run_once()

    hook = env.hook(hook_id)
    assert not hook.enabled and hook.disabled_reason and "410" in hook.disabled_reason
    assert env.attempts(first, hook_id)[0].status_code == 410
    with env.database.reading() as db:
        mine = {d.event_id: d.status for d, _ in outbox.for_webhook(db, hook_id)}
        others = {d.status for d, _ in outbox.for_webhook(db, other_id)}
    assert mine == {first: outbox.FAILED, second: outbox.FAILED}
    assert others == {outbox.DELIVERED}  # the other subscription is untouched
    assert len(env.receiver.to("/hook")) == 1
    # nothing more is queued for it, nor sent
    third = env.emit()
    env.dispatcher().run_once()
    with env.database.reading() as db:
        assert third not in {d.event_id for d, _ in outbox.for_webhook(db, hook_id)}
    assert len(env.receiver.to("/hook")) == 1


def test_network_errors_and_timeouts_are_retried(env: Env) -> None:
    with receiving() as closed:
        url = closed.url()
    env.subscribe(url)  # nothing listens there any more
    event_id = env.emit()
    dispatcher = env.dispatcher()
    dispatcher.run_once()
    delivery = env.delivery(event_id)
    assert delivery.status == outbox.PENDING
    assert delivery.last_status_code is None
    assert delivery.last_error == "connection refused"

    hang = threading.Event()
    slow = env.configured(webhook_timeout_seconds=0.2)
    slow_hook, _ = env.subscribe(env.receiver.url("/slow"), [events.PATROL_REQUESTED],
                                 settings=slow)
    env.receiver.script("/slow", Reply(200, hang=hang))
    slow_id = env.emit(events.PATROL_REQUESTED)
    env.dispatcher(settings=slow).run_once()
    hang.set()
    delivery = env.delivery(slow_id, slow_hook)
    assert delivery.status == outbox.PENDING
    assert delivery.last_error == "timed out after 0.2 s"


def test_a_refused_target_fails_at_once(env: Env) -> None:
    """A subscription made while allowed, whose target the guard refuses at delivery (the
    operator removed it from OBJMAP_WEBHOOK_ALLOW, or DNS now answers an internal
    address): failed without a request and without retries."""
    env.subscribe()
    event_id = env.emit()
    strict = env.configured(webhook_allow="")
    env.dispatcher(settings=strict).run_once()
    delivery = env.delivery(event_id)
    assert delivery.status == outbox.FAILED
    assert delivery.last_error and delivery.last_error.startswith(
        "refused: 127.0.0.1 is a loopback address")
    assert env.receiver.requests == []

    # DNS rebinding: the name passed the check at subscription, now it answers metadata
    with env.database.writing() as db:
        named = webhook_repo.create(
            db, "home", env.receiver.url("/hook", host="hook.example"), None,
            SecretBox.from_settings(env.settings).encrypt(new_secret())).id
    rebound = env.emit()
    guard = Guard(resolver=lambda host, port: ["169.254.169.254"])
    env.dispatcher(env.channel(guard=guard)).run_once()
    delivery = env.delivery(rebound, named)
    assert delivery.status == outbox.FAILED
    assert "169.254.169.254 is a link-local address" in (delivery.last_error or "")
    assert env.receiver.requests == []


def test_rotation_signs_with_both_secrets_during_the_overlap(env: Env) -> None:
    hook_id, old = env.subscribe()
    with env.database.writing() as db:
        hook = db.get(Webhook, hook_id)
        assert hook is not None
        new = webhook_service.rotate(db, hook, env.configured(
            secret_rotation_overlap_seconds=0.6))
    assert new != old and new.startswith("whsec_")
    during = env.emit()
    env.dispatcher().run_once()
    [request] = env.receiver.wait_for(1)
    assert len(request.headers["webhook-signature"].split(" ")) == 2
    assert verify(old, request) == verify(new, request) == env.payload(during)

    time.sleep(0.7)  # the overlap is over: the old secret no longer signs
    after = env.emit()
    env.dispatcher().run_once()
    request = env.receiver.wait_for(2)[1]
    assert request.headers["webhook-id"] == after
    assert len(request.headers["webhook-signature"].split(" ")) == 1
    verify(new, request)
    with pytest.raises(WebhookVerificationError):
        verify(old, request)

    with env.database.writing() as db:  # no overlap at all
        hook = db.get(Webhook, hook_id)
        assert hook is not None
        newest = webhook_service.rotate(db, hook, env.configured(
            secret_rotation_overlap_seconds=0))
    env.emit()
    env.dispatcher().run_once()
    request = env.receiver.wait_for(3)[2]
    verify(newest, request)
    with pytest.raises(WebhookVerificationError):
        verify(new, request)


def test_secrets_are_encrypted_at_rest_and_never_logged(
        env: Env, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    hook_id, secret = env.subscribe()
    env.receiver.script("/hook", Reply(500))
    env.emit()
    dispatcher = env.dispatcher()
    run_until(dispatcher, lambda: len(env.receiver.requests) == 2)
    with env.database.writing() as db:
        hook = db.get(Webhook, hook_id)
        assert hook is not None
        rotated = webhook_service.rotate(db, hook, env.settings)
    env.emit()
    run_until(dispatcher, lambda: len(env.receiver.requests) == 3)

    with env.database.reading() as db:
        stored = db.execute(text("SELECT secret, previous_secret FROM webhooks")).one()
        dumped = " ".join(str(v) for row in db.execute(text(
            "SELECT * FROM webhooks")).all() for v in row)
    key_material = secret.removeprefix("whsec_")
    for clear in (secret, key_material, rotated, rotated.removeprefix("whsec_")):
        assert clear not in dumped
    box = SecretBox.from_settings(env.settings)
    assert box.decrypt(stored.secret) == rotated
    assert box.decrypt(stored.previous_secret) == secret
    key_file = env.settings.data_dir / "secret.key"
    assert key_file.stat().st_mode & 0o777 == 0o600
    logged = caplog.text + " ".join(repr(r.args) for r in caplog.records)
    for clear in (key_material, rotated.removeprefix("whsec_"),
                  key_file.read_text().strip()):
        assert clear not in logged
    assert "HTTP 500" in caplog.text  # the failed attempt was logged, without secrets
    # the receiver's body is never recorded
    with env.database.reading() as db:
        errors = " ".join(str(e) for (e,) in db.execute(text(
            "SELECT error FROM delivery_attempts")).all())
    assert BODY_MARKER.decode() not in errors


def test_an_undecryptable_secret_is_a_clear_retried_error(env: Env) -> None:
    env.subscribe()
    event_id = env.emit()
    other_key = env.configured(secret_key=Fernet.generate_key().decode())
    env.dispatcher(settings=other_key).run_once()
    delivery = env.delivery(event_id)
    assert delivery.status == outbox.PENDING
    assert delivery.last_error and "OBJMAP_SECRET_KEY" in delivery.last_error
    assert env.receiver.requests == []
    # the right key again: delivered at the next attempt
    run_until(env.dispatcher(), lambda: env.delivery(event_id).status == outbox.DELIVERED)


def test_signing_keeps_to_the_library_api_that_takes_text(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """standardwebhooks 1.0 (allowed by the pyproject) signs ``f"{id}.{ts}.{data}"``:
    given bytes, it signed ``b'...'`` and no delivery verified."""
    class TextOnly(Verifier):
        def sign(self, msg_id: str, timestamp: datetime, data: str | bytes) -> str:
            return super().sign(msg_id, timestamp, f"{data}")  # 1.0's formatting

    monkeypatch.setattr(channel, "Signer", TextOnly)
    secret, body, at = new_secret(), '{"type":"x","note":"caf\u00e9"}'.encode(), utcnow()
    headers = channel.signature_headers("msg_1", body, (secret,), at)
    assert Verifier(secret).verify(body, headers) == {"type": "x", "note": "caf\u00e9"}


@pytest.mark.parametrize("concurrency", [4, 1])
def test_a_hanging_receiver_delays_only_its_own_deliveries(env: Env, concurrency: int) -> None:
    """Subscriptions are sent to at once (``OBJMAP_WEBHOOK_CONCURRENCY``): the healthy one
    gets both events while the other hangs on the first; a subscription's own deliveries
    still go one at a time, in order. With a concurrency of 1, everything waits."""
    hang = threading.Event()
    settings = env.configured(webhook_timeout_seconds=5.0, webhook_concurrency=concurrency)
    env.subscribe(env.receiver.url("/slow"), settings=settings)
    env.subscribe(env.receiver.url("/fast"), settings=settings)
    env.receiver.script("/slow", Reply(200, hang=hang))
    emitted = [env.emit(), env.emit()]
    dispatcher = env.dispatcher(settings=settings)
    sending = threading.Thread(target=dispatcher.run_once)
    sending.start()
    try:
        env.receiver.wait_for(1, "/slow", timeout=3.0)
        if concurrency > 1:
            fast = env.receiver.wait_for(2, "/fast", timeout=3.0)
            assert [r.headers["webhook-id"] for r in fast] == emitted
        else:  # the fast one's deliveries claimed after the hanging one wait for it
            time.sleep(0.5)
            assert len(env.receiver.to("/fast")) < 2
        assert len(env.receiver.to("/slow")) == 1  # the second waits behind the first
    finally:
        hang.set()
        sending.join(20)
    assert not sending.is_alive()
    slow = env.receiver.to("/slow")
    assert [r.headers["webhook-id"] for r in slow] == emitted
    assert [r.headers["webhook-id"] for r in env.receiver.to("/fast")] == emitted


def test_a_hanging_receiver_does_not_hold_later_events_of_others(env: Env) -> None:
    """The running dispatcher claims again while a subscription is still being sent to:
    an event emitted while one receiver hangs reaches the others at once."""
    hang = threading.Event()
    settings = env.configured(webhook_timeout_seconds=5.0, notify_poll_seconds=0.05)
    env.subscribe(env.receiver.url("/slow"), settings=settings)
    env.subscribe(env.receiver.url("/fast"), settings=settings)
    env.receiver.script("/slow", Reply(200, hang=hang))
    first = env.emit()
    dispatcher = env.dispatcher(settings=settings)
    dispatcher.start_thread()
    try:
        env.receiver.wait_for(1, "/slow", timeout=3.0)
        env.receiver.wait_for(1, "/fast", timeout=3.0)
        later = env.emit()  # emitted while /slow still hangs on the first
        fast = env.receiver.wait_for(2, "/fast", timeout=3.0)
        assert [r.headers["webhook-id"] for r in fast] == [first, later]
        assert len(env.receiver.to("/slow")) == 1
        hang.set()  # then the slow one gets its events, in order
        slow = env.receiver.wait_for(2, "/slow", timeout=10.0)
        assert [r.headers["webhook-id"] for r in slow] == [first, later]
    finally:
        hang.set()
        dispatcher.stop(timeout=20)
