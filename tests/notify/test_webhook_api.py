"""The webhook routes over the real app with its in-process worker and dispatcher: a
subscription, its secret shown once, deliveries of real events verified with the
``standardwebhooks`` package, the delivery log, replay, rotation and the SSRF check."""

from __future__ import annotations

import socket
import sqlite3
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from standardwebhooks.webhooks import WebhookVerificationError

from app.notify import events
from tests.conftest import ADMIN_HEADERS, migrated_database, serve
from tests.notify.receiver import BODY_MARKER, Receiver, Reply, receiving
from tests.notify.webhook_env import SCHEDULE_TEXT, verify

API = "/api/v1"


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def app_client(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
               postgres_available: bool) -> Iterator[TestClient]:
    tmp = tmp_path_factory.mktemp(f"webhook-api-{request.param}")
    with migrated_database(request.param, tmp, postgres_available) as url, serve(
            tmp, url, webhook_allow="127.0.0.1", webhook_retry_schedule=SCHEDULE_TEXT,
            notify_poll_seconds=0.05) as client:
        client.headers.update(ADMIN_HEADERS)
        yield client


def test_the_ssrf_check_resolves_the_host_outside_the_write_lock(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Subscribing and enabling resolve the URL's host (the SSRF guard) with no write
    transaction open, so a slow resolver never holds SQLite's write lock: the resolver
    here takes that lock itself, without waiting, each time it answers."""
    with migrated_database("sqlite", tmp_path, False) as url, \
            serve(tmp_path, url, in_process_worker=False) as client:
        path = url.removeprefix("sqlite:///")
        lookups: list[tuple[str, bool]] = []
        real = socket.getaddrinfo

        def resolve(host: str, port: Any, *args: Any, **kwargs: Any) -> list[Any]:
            if host != "hooks.home.test":  # the service's own addresses, for instance
                return real(host, port, *args, **kwargs)
            locked = False
            probe = sqlite3.connect(path, timeout=0)
            try:
                probe.execute("BEGIN IMMEDIATE")
                probe.rollback()
            except sqlite3.OperationalError:
                locked = True
            finally:
                probe.close()
            lookups.append((host, locked))
            return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", ("192.168.1.20", port))]

        monkeypatch.setattr(socket, "getaddrinfo", resolve)
        client.headers.update(ADMIN_HEADERS)
        assert client.put(f"{API}/sites/home", json={"name": "Home"}).status_code == 201
        r = client.post(f"{API}/sites/home/webhooks",
                        json={"url": "http://hooks.home.test:8123/objmap"})
        assert r.status_code == 201, r.text
        with sqlite3.connect(path) as db:
            db.execute("UPDATE webhooks SET enabled = 0, disabled_reason = '410 Gone'")
        r = client.post(f"{API}/sites/home/webhooks/{r.json()['id']}/enable")
        assert r.status_code == 200 and r.json()["enabled"] is True, r.text
        assert lookups == [("hooks.home.test", False)] * 2


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    with receiving() as r:
        yield r


@pytest.fixture
def site(app_client: TestClient) -> str:
    slug = f"home-{uuid.uuid4().hex[:8]}"
    r = app_client.put(f"{API}/sites/{slug}", json={"name": "Home"})
    assert r.status_code == 201, r.text
    return slug


def alarm(client: TestClient, site: str) -> str:
    r = client.post(f"{API}/sites/{site}/alarms", json={"fired_at": "2026-12-13T21:13:46Z"})
    assert r.status_code == 202, r.text
    return str(r.json()["alarm"]["id"])


def wait_deliveries(client: TestClient, site: str, hook: str, done: Any,
                    timeout: float = 10.0) -> list[dict[str, Any]]:
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"{API}/sites/{site}/webhooks/{hook}/deliveries")
        assert r.status_code == 200, r.text
        if done(r.json()):
            return list(r.json())
        if time.monotonic() > deadline:
            pytest.fail(f"deliveries not as expected after {timeout} s: {r.json()}")
        time.sleep(0.02)


def test_subscribe_list_get_delete(app_client: TestClient, site: str,
                                   receiver: Receiver) -> None:
    client = app_client
    r = client.post(f"{API}/sites/{site}/webhooks",
                    json={"url": receiver.url(), "events": [events.ALARM_ANSWERED,
                                                            events.PATROL_REQUESTED,
                                                            events.ALARM_ANSWERED]})
    assert r.status_code == 201, r.text
    created = r.json()
    assert created["secret"].startswith("whsec_")
    assert created["events"] == [events.ALARM_ANSWERED, events.PATROL_REQUESTED]
    assert created["url"] == receiver.url() and created["enabled"] is True
    assert r.headers["location"] == f"{API}/sites/{site}/webhooks/{created['id']}"
    everything = client.post(f"{API}/sites/{site}/webhooks", json={"url": receiver.url("/all")})
    assert everything.status_code == 201 and everything.json()["events"] is None

    listed = client.get(f"{API}/sites/{site}/webhooks")
    assert listed.status_code == 200
    assert [h["id"] for h in listed.json()] == [created["id"], everything.json()["id"]]
    one = client.get(f"{API}/sites/{site}/webhooks/{created['id']}")
    assert one.status_code == 200
    assert one.json() == {k: v for k, v in created.items() if k != "secret"}
    for text in (listed.text, one.text, client.get("/openapi.json").text):
        assert created["secret"] not in text and "whsec_" not in text.replace(
            "(whsec_...)", "")

    assert client.delete(f"{API}/sites/{site}/webhooks/{created['id']}").status_code == 204
    for method in ("GET", "DELETE"):
        gone = client.request(method, f"{API}/sites/{site}/webhooks/{created['id']}")
        assert gone.status_code == 404
        assert gone.headers["content-type"].startswith("application/problem+json")
    assert [h["id"] for h in client.get(f"{API}/sites/{site}/webhooks").json()] == [
        everything.json()["id"]]


@pytest.mark.parametrize(("body", "location", "words"), [
    ({"url": "http://x/", "events": ["alarm.answered", "alarm.exploded"]},
     "body.events[1]", "unknown event type 'alarm.exploded'"),
    ({"url": "http://x/", "events": []}, "body.events", "at least one"),
    ({"url": "http://169.254.169.254/latest/meta-data/"}, "body.url", "link-local"),
    ({"url": "http://[::1]:8000/"}, "body.url", "loopback"),
    ({"url": "ftp://192.168.1.2/"}, "body.url", "only http and https"),
    ({"url": "http://no-such-host.invalid/"}, "body.url", "does not resolve"),
    ({"url": "not a url"}, "body.url", ""),
    ({}, "body.url", ""),
    ({"url": "http://192.168.1.2/" + "x" * 2100}, "body.url", ""),
])
def test_invalid_subscriptions_name_the_field(app_client: TestClient, site: str,
                                              body: dict[str, Any], location: str,
                                              words: str) -> None:
    r = app_client.post(f"{API}/sites/{site}/webhooks", json=body)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert location in [e["location"] for e in doc["errors"]], doc
    assert words in doc["detail"], doc
    assert app_client.get(f"{API}/sites/{site}/webhooks").json() == []


def test_ssrf_targets_are_refused_without_the_allow_list(tmp_path: Path) -> None:
    """With an empty OBJMAP_WEBHOOK_ALLOW: metadata, a database port on loopback and a
    name resolving to loopback are refused at subscription; private LAN addresses are
    fine."""
    with migrated_database("sqlite", tmp_path, False) as url, \
            serve(tmp_path, url, in_process_worker=False) as client:
        client.headers.update(ADMIN_HEADERS)
        assert client.put(f"{API}/sites/home", json={"name": "Home"}).status_code == 201
        for target, why in [("http://169.254.169.254/latest/meta-data/", "link-local"),
                            ("http://127.0.0.1:5432/", "loopback"),
                            ("http://localhost:8000/hook", "loopback")]:
            r = client.post(f"{API}/sites/home/webhooks", json={"url": target})
            assert r.status_code == 422, r.text
            assert r.json()["errors"][0]["location"] == "body.url"
            assert why in r.json()["detail"]
        ok = client.post(f"{API}/sites/home/webhooks",
                         json={"url": "http://192.168.1.20:8123/api/webhook/objmap"})
        assert ok.status_code == 201, ok.text


def test_events_are_delivered_logged_and_replayed(app_client: TestClient, site: str,
                                                  receiver: Receiver) -> None:
    client = app_client
    receiver.script("/hook", Reply(500))
    hook = client.post(f"{API}/sites/{site}/webhooks",
                       json={"url": receiver.url(), "events": [events.PATROL_REQUESTED]}).json()
    alarm_id = alarm(client, site)

    got = receiver.wait_for(2)  # a 500, then the retry
    event_id = got[0].headers["webhook-id"]
    assert got[1].headers["webhook-id"] == event_id
    for request in got:
        payload = verify(hook["secret"], request)
        assert payload["type"] == events.PATROL_REQUESTED
        assert payload["data"]["alarm"]["id"] == alarm_id
    [delivery] = wait_deliveries(client, site, hook["id"],
                                 lambda ds: ds and ds[0]["status"] == "delivered")
    assert delivery["event"] == {"id": event_id, "type": events.PATROL_REQUESTED,
                                 "created_at": delivery["event"]["created_at"]}
    assert delivery["attempts"] == 2 and delivery["next_attempt_at"] is None
    assert [(a["status_code"], a["error"]) for a in delivery["log"]] == [
        (500, "HTTP 500"), (200, None)]
    assert all(a["duration_ms"] >= 0 and a["attempted_at"] for a in delivery["log"])
    log_text = client.get(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries").text
    assert BODY_MARKER.decode() not in log_text and hook["secret"] not in log_text

    r = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries/"
                    f"{delivery['id']}/replay")
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "pending" and r.json()["attempts"] == 0
    again = receiver.wait_for(3)[2]
    assert again.headers["webhook-id"] == event_id
    verify(hook["secret"], again)
    [delivery] = wait_deliveries(client, site, hook["id"],
                                 lambda ds: ds[0]["status"] == "delivered"
                                 and len(ds[0]["log"]) == 3)
    assert [a["status_code"] for a in delivery["log"]] == [500, 200, 200]

    missing = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries/nope/replay")
    assert missing.status_code == 404
    assert client.get(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries",
                      params={"limit": 0}).status_code == 422


def test_rotation_over_http(app_client: TestClient, site: str, receiver: Receiver) -> None:
    client = app_client
    hook = client.post(f"{API}/sites/{site}/webhooks", json={"url": receiver.url()}).json()
    r = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/rotate")
    assert r.status_code == 200, r.text
    rotated = r.json()
    assert rotated["secret"].startswith("whsec_") and rotated["secret"] != hook["secret"]
    assert rotated["previous_secret_until"] is not None  # the default overlap: a day
    listed = client.get(f"{API}/sites/{site}/webhooks/{hook['id']}")
    assert rotated["secret"] not in listed.text
    alarm(client, site)
    [request] = receiver.wait_for(1)
    assert verify(hook["secret"], request) == verify(rotated["secret"], request)
    with pytest.raises(WebhookVerificationError):
        verify("whsec_" + "A" * 43, request)


def disabled_by_gone(client: TestClient, site: str,
                     receiver: Receiver) -> tuple[dict[str, Any], dict[str, Any]]:
    """A subscription its receiver disabled with 410 Gone, and the delivery that failed."""
    receiver.script("/hook", Reply(410))
    hook = client.post(f"{API}/sites/{site}/webhooks", json={"url": receiver.url()}).json()
    alarm(client, site)
    [delivery] = wait_deliveries(client, site, hook["id"],
                                 lambda ds: ds and ds[0]["status"] == "failed")
    shown = client.get(f"{API}/sites/{site}/webhooks/{hook['id']}").json()
    assert shown["enabled"] is False and "410" in shown["disabled_reason"]
    return hook, delivery


def test_a_disabled_subscription_is_not_replayed(app_client: TestClient, site: str,
                                                 receiver: Receiver) -> None:
    client = app_client
    hook, delivery = disabled_by_gone(client, site, receiver)
    r = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries/"
                    f"{delivery['id']}/replay")
    assert r.status_code == 409, r.text
    assert r.headers["content-type"].startswith("application/problem+json")


def test_a_disabled_subscription_is_enabled_again(app_client: TestClient, site: str,
                                                  receiver: Receiver) -> None:
    client = app_client
    hook, delivery = disabled_by_gone(client, site, receiver)

    receiver.script("/hook", Reply(200))  # the receiver has been fixed
    r = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/enable")
    assert r.status_code == 200, r.text
    assert r.json()["enabled"] is True and r.json()["disabled_reason"] is None
    assert "secret" not in r.json()
    # the failed delivery stays failed until it is replayed; new events are delivered
    assert wait_deliveries(client, site, hook["id"], bool)[0]["status"] == "failed"
    r = client.post(f"{API}/sites/{site}/webhooks/{hook['id']}/deliveries/"
                    f"{delivery['id']}/replay")
    assert r.status_code == 202, r.text
    alarm(client, site)
    got = receiver.wait_for(3)  # the 410, the replay, the new alarm's event
    assert {g.headers["webhook-id"] for g in got[1:]} >= {got[0].headers["webhook-id"]}
    for request in got:
        verify(hook["secret"], request)
    wait_deliveries(client, site, hook["id"],
                    lambda ds: len(ds) == 2 and all(d["status"] == "delivered" for d in ds))
    missing = client.post(f"{API}/sites/{site}/webhooks/nope/enable")
    assert missing.status_code == 404
