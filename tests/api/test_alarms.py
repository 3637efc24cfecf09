"""Alarms beyond the contract's minimum: answers ranked by surprise with what the patrol
did not check and a summary text; idempotency that refuses a reused key; the secret alarm
URL for Home Assistant; alarms that no patrol answers in time.

Each backend gets one app for the module (the in-process worker and the notification
dispatcher running); tests use sites of their own.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db.database import Database
from app.db.models import Event
from app.services import alarms
from tests.conftest import ADMIN_HEADERS, make_settings, migrated_database, serve, wait_for_job
from tests.factories import manifest

H = ADMIN_HEADERS
API = "/api/v1"
ZONE = "Europe/Paris"
# patrols in the evening of 2 and 3 November 2026 (UTC+1 in Paris), and the morning between
EVENING = datetime(2026, 11, 2, 18, 30, tzinfo=UTC)
FIRED = datetime(2026, 11, 3, 20, 13, 46, tzinfo=UTC)
CUP, LAPTOP, TV = [2.0, 0.0, 0.8], [2.5, 0.5, 0.8], [3.0, 0.8, 1.0]
COUCH, BOTTLE, CHAIR = [3.5, -1.5, 0.4], [3.0, -0.6, 0.8], [22.0, 20.0, 0.5]
COUCH_SIZE = [2.0, 0.9, 0.8]


def rfc3339(when: datetime) -> str:
    return when.astimezone(UTC).isoformat().replace("+00:00", "Z")


def patrol(objects: list[tuple[str, list[float]]], start: datetime, name: str,
           other_room: bool = True) -> dict[str, Any]:
    """A patrol of the living room (``objects``) and, unless told otherwise, of a room far
    away with a chair in it."""
    doc = manifest(objects=objects, start=start, name=name)
    for frame in doc["frames"]:
        for det in frame["detections"]:
            if det["label"] == "couch":
                det["box3d"]["size"] = list(COUCH_SIZE)
    if other_room:
        far = manifest(objects=[("chair", CHAIR)], camera_at=[20.0, 20.0, 1.1], start=start)
        offset = len(doc["frames"]) + 2.0
        for frame in far["frames"]:
            doc["frames"].append({**frame, "t": frame["t"] + offset})
        doc["ended_at"] = rfc3339(start + timedelta(seconds=offset + len(far["frames"]) + 5))
    return doc


def upload(client: TestClient, site: str, doc: dict[str, Any]) -> dict[str, Any]:
    r = client.post(f"{site}/sessions", json=doc, headers=H)
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job"]["id"])
    assert job["status"] == "succeeded", job
    return r.json()["session"]


def assert_problem(r: Any, status: int, location: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    if location is not None:
        assert location in doc["detail"], doc
        assert location in [e["location"] for e in doc["errors"]], doc
    return doc


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def kind(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def backend(kind: str, tmp_path_factory: pytest.TempPathFactory,
            postgres_available: bool) -> Iterator[tuple[Path, str]]:
    tmp = tmp_path_factory.mktemp(f"alarms-{kind}")
    with migrated_database(kind, tmp, postgres_available) as url:
        yield tmp, url


@pytest.fixture
def fresh(kind: str, tmp_path: Path, postgres_available: bool) -> Iterator[str]:
    """A database of the module's backend for one test (SQLite lets one worker in)."""
    with migrated_database(kind, tmp_path, postgres_available) as url:
        yield url


@pytest.fixture(scope="module")
def server(backend: tuple[Path, str]) -> Iterator[TestClient]:
    tmp, url = backend
    with serve(tmp, url, timezone=ZONE, public_url="https://objmap.example",
               notify_poll_seconds=0.05) as client:
        yield client


@pytest.fixture
def site(server: TestClient) -> str:
    slug = f"t-{uuid.uuid4().hex[:12]}"
    r = server.put(f"{API}/sites/{slug}", json={"name": "Test"}, headers=H)
    assert r.status_code == 201, r.text
    return f"{API}/sites/{slug}"


def events_of(url: str, site: str, kind: str) -> list[dict[str, Any]]:
    database = Database.connect(url)
    try:
        with database.reading() as db:
            rows = db.scalars(select(Event).where(Event.site_id == site.rsplit("/", 1)[-1],
                                                  Event.type == kind)
                              .order_by(Event.created_at))
            return [e.payload for e in rows]
    finally:
        database.dispose()


# ---------------------------------------------------------------- the answer


def test_answer_is_ranked_by_surprise_with_what_was_not_checked(
        server: TestClient, site: str, backend: tuple[Path, str]) -> None:
    room = [("cup", CUP), ("laptop", LAPTOP), ("tv", TV), ("couch", COUCH)]
    sessions = [upload(server, site, patrol(room, EVENING + timedelta(hours=12 * k),
                                            f"patrol {k}")) for k in range(3)]
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(FIRED), "source": "hall"},
                    headers=H)
    assert r.status_code == 202, r.text
    alarm = r.json()["alarm"]
    assert alarm["status"] == "waiting"
    assert alarm["reference_session"]["id"] == sessions[-1]["id"]
    # the alarm check: laptop and tv gone, the cup moved, a bottle new, the far room skipped
    after = [("cup", [CUP[0], CUP[1] + 0.6, CUP[2]]), ("couch", COUCH), ("bottle", BOTTLE)]
    check = upload(server, site, patrol(after, FIRED + timedelta(minutes=10), "alarm check",
                                        other_room=False))
    shown = server.get(f"{site}/alarms/{alarm['id']}", headers=H).json()
    assert shown["status"] == "answered", shown
    answer = shown["answer"]
    assert answer["to"]["id"] == check["id"]
    kinds = [(c["type"], c["label"]) for c in answer["changes"]]
    assert set(kinds[:2]) == {("missing", "laptop"), ("missing", "tv")}, kinds
    assert kinds[-1] == ("unobserved", "chair"), kinds
    assert ("moved", "cup") in kinds and ("new", "bottle") in kinds, kinds
    scores = [c["surprise"] for c in answer["changes"] if c["type"] != "unobserved"]
    assert all(isinstance(s, float) and s > 0 for s in scores), answer["changes"]
    assert scores == sorted(scores, reverse=True)
    assert answer["changes"][-1]["surprise"] is None
    by_label = {c["label"]: c for c in answer["changes"]}
    assert by_label["cup"]["surprise"] < by_label["laptop"]["surprise"]
    assert by_label["laptop"]["near"] == "couch"
    # the contract's document is all there
    assert answer["counts"] == {"new": 1, "missing": 2, "moved": 1, "unobserved": 1,
                                "unchanged": 1}
    assert [u["label"] for u in answer["unobserved"]] == ["chair"]
    assert answer["unobserved_total"] == 1
    assert answer["unobserved"][0]["position"] == by_label["chair"]["before"]["position"]
    # a text for a phone, in the site's time zone (19:30 in Paris is 18:30 UTC)
    summary = answer["summary"]
    assert summary.startswith("Missing since 19:30: "), summary
    assert "laptop (near the couch)" in summary and "tv" in summary
    assert "New: bottle" in summary and "Moved: cup (0.6 m" in summary, summary
    assert summary.endswith("Not checked: 1 object (chair)."), summary
    # the event carries the same answer
    _, url = backend
    (event,) = events_of(url, site, "alarm.answered")
    assert event["data"]["alarm"]["answer"]["summary"] == summary
    assert event["data"]["alarm"]["answer"]["changes"][0]["surprise"] == scores[0]
    # and changes.detected, for the same patrol, ranks its changes the same way
    detected = events_of(url, site, "changes.detected")[-1]["data"]["changes"]
    assert [c["object_id"] for c in detected] == [
        c["object_id"] for c in answer["changes"] if c["type"] != "unobserved"]


def test_answer_without_a_reference_says_so(server: TestClient, site: str) -> None:
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(FIRED)}, headers=H)
    alarm = r.json()["alarm"]
    upload(server, site, patrol([("cup", CUP)], FIRED + timedelta(minutes=5), "first"))
    answer = server.get(f"{site}/alarms/{alarm['id']}", headers=H).json()["answer"]
    assert answer["from"] is None
    assert answer["summary"].startswith("No patrol before the alarm"), answer["summary"]


def test_answer_with_nothing_changed(server: TestClient, site: str) -> None:
    upload(server, site, patrol([("cup", CUP)], EVENING, "before", other_room=False))
    upload(server, site, patrol([("cup", CUP)], FIRED + timedelta(minutes=5), "after",
                                other_room=False))
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(FIRED)}, headers=H)
    answer = r.json()["alarm"]["answer"]
    # the reference patrol was the day before: its date is in the text
    assert answer["summary"] == "Nothing missing, new or moved since 2 Nov 19:30.", answer


# ---------------------------------------------------------------- idempotency


@pytest.mark.parametrize("how", ["header", "event_id"])
def test_a_reused_key_with_another_body_is_refused(server: TestClient, site: str,
                                                   how: str) -> None:
    body: dict[str, Any] = {"fired_at": "2026-12-01T12:00:00Z", "source": "pir"}
    headers = dict(H)
    if how == "header":
        headers["Idempotency-Key"] = "alarm-7"
    else:
        body["event_id"] = "ha-7"
    first = server.post(f"{site}/alarms", json=body, headers=headers)
    assert first.status_code == 202, first.text
    # the same request again (another spelling of the same instant): the same alarm
    same = dict(body, fired_at="2026-12-01T13:00:00+01:00")
    again = server.post(f"{site}/alarms", json=same, headers=headers)
    assert again.status_code == 202, again.text
    assert again.json()["alarm"]["id"] == first.json()["alarm"]["id"]
    assert again.headers["idempotent-replayed"] == "true"
    # another request with the same key: a problem naming the key, nothing stored
    for changed in (dict(body, source="door"), dict(body, fired_at="2026-12-01T12:00:01Z"),
                    dict(body, details={"zone": 1})):
        where = "header.idempotency-key" if how == "header" else "body.event_id"
        doc = assert_problem(server.post(f"{site}/alarms", json=changed, headers=headers),
                             422, where)
        assert doc["type"].endswith("/idempotency-key-reused")
    assert len(server.get(f"{site}/alarms", headers=H).json()) == 1


# ---------------------------------------------------------------- the secret alarm URL


def make_hook(client: TestClient, site: str, name: str = "Home Assistant",
              headers: dict[str, str] = H) -> dict[str, Any]:
    r = client.post(f"{site}/alarm-hooks", json={"name": name}, headers=headers)
    assert r.status_code == 201, r.text
    return r.json()


def test_hook_secret_is_shown_once_and_revocable(server: TestClient, site: str) -> None:
    hook = make_hook(server, site)
    secret, url = hook["secret"], hook["url"]
    assert secret.startswith(hook["prefix"]) and len(secret) >= 40
    assert url == f"https://objmap.example/api/v1/hooks/alarm/{secret}"
    listed = server.get(f"{site}/alarm-hooks", headers=H)
    assert listed.status_code == 200
    assert [h["id"] for h in listed.json()] == [hook["id"]]
    assert secret not in listed.text
    assert listed.json()[0]["revoked_at"] is None
    assert "url" not in listed.json()[0] and "secret" not in listed.json()[0]
    # a site token manages its own site's hooks
    token = server.post(f"{site}/tokens", json={"name": "ha"}, headers=H).json()["token"]
    own = {"Authorization": f"Bearer {token}"}
    second = make_hook(server, site, "garage", own)
    assert second["secret"] != secret
    path = "/api/v1/hooks/alarm/"
    assert server.post(path + secret).status_code == 202
    r = server.delete(f"{site}/alarm-hooks/{hook['id']}", headers=own)
    assert r.status_code == 204, r.text
    assert_problem(server.post(path + secret), 404)
    assert_problem(server.delete(f"{site}/alarm-hooks/{hook['id']}", headers=H), 404)
    assert server.post(path + second["secret"]).status_code == 202
    revoked = {h["id"]: h["revoked_at"] for h in
               server.get(f"{site}/alarm-hooks", headers=H).json()}
    assert revoked[hook["id"]] is not None and revoked[second["id"]] is None


@pytest.mark.parametrize("how", ["empty", "json", "form", "text"])
def test_hook_raises_an_alarm_from_any_simple_body(server: TestClient, site: str,
                                                   how: str) -> None:
    hook = make_hook(server, site, "Home Assistant")
    path = f"/api/v1/hooks/alarm/{hook['secret']}"
    before = datetime.now(UTC) - timedelta(seconds=1)
    if how == "empty":
        r = server.post(path)
    elif how == "json":
        r = server.post(path, json={"fired_at": "2026-11-03T22:13:46+01:00", "kind": "smoke",
                                    "details": {"sensor": "binary_sensor.hall"}})
    elif how == "form":
        r = server.post(path, data={"source": "hall sensor", "entity": "binary_sensor.hall"})
    else:
        r = server.post(path, content=b"door opened", headers={"Content-Type": "text/plain"})
    assert r.status_code == 202, r.text
    alarm = r.json()["alarm"]
    assert set(alarm) == {"id", "status", "fired_at", "reference_session"}  # no answer here
    assert r.headers["location"] == f"{site}/alarms/{alarm['id']}"
    shown = server.get(f"{site}/alarms/{alarm['id']}", headers=H).json()
    fired = datetime.fromisoformat(shown["fired_at"].replace("Z", "+00:00"))
    if how == "json":
        assert shown["fired_at"] == "2026-11-03T21:13:46Z"
        assert shown["kind"] == "smoke" and shown["source"] == "Home Assistant"
        assert shown["details"] == {"sensor": "binary_sensor.hall"}
    else:
        assert before <= fired <= datetime.now(UTC) + timedelta(seconds=1)
    if how == "form":
        assert shown["source"] == "hall sensor"
        assert shown["details"] == {"entity": "binary_sensor.hall"}
    if how == "text":
        assert shown["details"] == {"message": "door opened"}


def test_hook_is_idempotent_on_event_id(server: TestClient, site: str) -> None:
    hook = make_hook(server, site)
    path = f"/api/v1/hooks/alarm/{hook['secret']}"
    body = {"event_id": "01HX-ha-context", "source": "hall"}
    one, two = server.post(path, json=body), server.post(path, json=body)
    assert one.status_code == two.status_code == 202
    assert one.json()["alarm"]["id"] == two.json()["alarm"]["id"]
    assert two.headers["idempotent-replayed"] == "true"
    assert_problem(server.post(path, json=dict(body, source="garage")), 422, "body.event_id")
    keyed = {"Idempotency-Key": "k-1"}
    assert server.post(path, headers=keyed).status_code == 202
    assert_problem(server.post(path, json={"kind": "x"}, headers=keyed), 422,
                   "header.idempotency-key")
    assert len(server.get(f"{site}/alarms", headers=H).json()) == 2


def test_hook_refuses_what_it_cannot_read(server: TestClient, site: str) -> None:
    hook = make_hook(server, site)
    path = f"/api/v1/hooks/alarm/{hook['secret']}"
    assert_problem(server.post(path, json={"fired_at": "tonight"}), 422, "body.fired_at")
    assert_problem(server.post(path, json={"fired_at": "2026-11-03T21:13:46"}), 422,
                   "body.fired_at")
    assert_problem(server.post(path, json=[1, 2]), 422, "body")
    assert_problem(server.post(path, content=b"{nope", headers={
        "Content-Type": "application/json"}), 422, "body")
    assert_problem(server.post(path, json={"details": "x"}), 422, "body.details")
    assert_problem(server.post(path, content=b"x", headers={
        "Content-Type": "image/png"}), 415, "header.content-type")
    assert server.get(f"{site}/alarms", headers=H).json() == []


def test_wrong_secret_is_not_found(server: TestClient) -> None:
    for secret in ("omh_" + "x" * 43, "nope", "a" * 200):
        doc = assert_problem(server.post(f"/api/v1/hooks/alarm/{secret}"), 404)
        assert secret not in doc["detail"]


def test_hook_secret_is_redacted_in_the_access_log() -> None:
    import logging

    from app.api.routes.alarm_hooks import RedactHookSecrets

    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1,
                               '%s - "%s %s HTTP/%s" %d', (
                                   "127.0.0.1:5", "POST", "/api/v1/hooks/alarm/omh_s3cret?x=1",
                                   "1.1", 202), None)
    assert RedactHookSecrets().filter(record)
    assert "omh_s3cret" not in record.getMessage()
    assert "/api/v1/hooks/alarm/***?x=1" in record.getMessage()


# ---------------------------------------------------------------- unanswered alarms


def test_unanswered_alarm_is_reported_once_and_answered_later(fresh: str,
                                                             tmp_path: Path) -> None:
    url = fresh
    with serve(tmp_path, url, alarm_answer_timeout_seconds=0.3,
               notify_poll_seconds=0.05) as client:
        slug = f"t-{uuid.uuid4().hex[:12]}"
        site = f"{API}/sites/{slug}"
        assert client.put(site, json={"name": "U"}, headers=H).status_code == 201
        upload(client, site, patrol([("cup", CUP)], EVENING, "before", other_room=False))
        fired = datetime.now(UTC)
        r = client.post(f"{site}/alarms", json={"fired_at": rfc3339(fired)}, headers=H)
        alarm_id = r.json()["alarm"]["id"]
        assert r.json()["alarm"]["status"] == "waiting"
        # the dispatcher's periodic task marks it, once
        deadline = time.monotonic() + 20
        while True:
            shown = client.get(f"{site}/alarms/{alarm_id}", headers=H).json()
            if shown["status"] != "waiting" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert shown["status"] == "unanswered", shown
        assert shown["answer"] is None
        time.sleep(0.3)
        (event,) = events_of(url, site, "alarm.unanswered")
        assert event["data"]["alarm"]["id"] == alarm_id
        assert event["data"]["alarm"]["status"] == "unanswered"
        assert event["data"]["links"]["alarm"].endswith(f"{site}/alarms/{alarm_id}")
        # a patrol that finishes late still answers it
        upload(client, site, patrol([], fired + timedelta(seconds=30), "late",
                                    other_room=False))
        shown = client.get(f"{site}/alarms/{alarm_id}", headers=H).json()
        assert shown["status"] == "answered", shown
        assert [c["type"] for c in shown["answer"]["changes"]] == ["missing"]
        assert len(events_of(url, site, "alarm.answered")) == 1
        assert len(events_of(url, site, "alarm.unanswered")) == 1


def test_expire_unanswered_counts_from_when_the_alarm_was_recorded(fresh: str,
                                                                 tmp_path: Path) -> None:
    """An alarm reported late (fired_at long ago) gets the full time for its patrol."""
    url = fresh
    settings = make_settings(tmp_path, url, alarm_answer_timeout_seconds=600)
    with serve(tmp_path, url, in_process_worker=False) as client:
        slug = f"t-{uuid.uuid4().hex[:12]}"
        site = f"{API}/sites/{slug}"
        assert client.put(site, json={"name": "U"}, headers=H).status_code == 201
        r = client.post(f"{site}/alarms", json={"fired_at": "2026-01-01T00:00:00Z"}, headers=H)
        alarm_id = r.json()["alarm"]["id"]
    database = Database.connect(url)
    try:
        now = datetime.now(UTC)
        assert alarms.expire_unanswered(database, settings, now) == 0
        assert alarms.expire_unanswered(database, settings, now + timedelta(seconds=601)) == 1
        assert alarms.expire_unanswered(database, settings, now + timedelta(seconds=700)) == 0
        with database.reading() as db:
            from app.db import alarms as repo

            alarm = repo.get(db, slug, alarm_id)
            assert alarm is not None and alarm.status == "unanswered"
            assert alarm.unanswered_at is not None
    finally:
        database.dispose()
    assert len(events_of(url, site, "alarm.unanswered")) == 1


def test_extra_fields_beyond_64_bit_integers_are_ignored_not_a_crash(
    client: TestClient,
) -> None:
    """Unknown fields are allowed and not kept; they must not reach the fingerprint's
    encoder (orjson refuses integers beyond 64 bits: a 500 before)."""
    client.put("/api/v1/sites/big", json={"name": "Big"}, headers=ADMIN_HEADERS)
    body = {"fired_at": "2026-12-01T12:00:00Z", "extra": 2**70}
    r = client.post("/api/v1/sites/big/alarms", content=json.dumps(body),
                    headers={**ADMIN_HEADERS, "Content-Type": "application/json",
                             "Idempotency-Key": "k1"})
    assert r.status_code == 202, r.text
    again = client.post("/api/v1/sites/big/alarms", content=json.dumps({**body, "extra": 1}),
                        headers={**ADMIN_HEADERS, "Content-Type": "application/json",
                                 "Idempotency-Key": "k1"})
    assert again.status_code == 202 and again.headers["idempotent-replayed"] == "true"


def test_a_late_upload_revises_the_answer(server: TestClient, site: str,
                                          backend: tuple[Path, str]) -> None:
    """The answer follows the session log: a patrol uploaded late that started after the
    alarm, before the one that answered it, is the alarm's patrol now; one that started
    between the reference and the alarm is its reference. Each revision is announced."""
    _, url = backend
    upload(server, site, patrol([("cup", CUP), ("laptop", LAPTOP)], EVENING, "evening",
                                other_room=False))
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(FIRED)}, headers=H)
    alarm_id = r.json()["alarm"]["id"]
    # the next morning's patrol answers it: the laptop is gone (and so is the cup)
    morning = upload(server, site, patrol([], FIRED + timedelta(hours=12), "morning",
                                          other_room=False))
    shown = server.get(f"{site}/alarms/{alarm_id}", headers=H).json()
    assert shown["answer_session"]["id"] == morning["id"]
    assert {c["label"] for c in shown["answer"]["changes"] if c["type"] == "missing"} == {
        "cup", "laptop"}
    assert "revised" not in shown["answer"]

    # a patrol 10 minutes after the alarm arrives late: only the laptop was gone then
    check = upload(server, site, patrol([("cup", CUP)], FIRED + timedelta(minutes=10),
                                        "alarm check", other_room=False))
    shown = server.get(f"{site}/alarms/{alarm_id}", headers=H).json()
    assert shown["status"] == "answered"
    assert shown["answer_session"]["id"] == check["id"]
    assert shown["answer"]["revised"] is True
    assert [(c["type"], c["label"]) for c in shown["answer"]["changes"]
            if c["type"] != "unchanged"] == [("missing", "laptop")]
    announced = events_of(url, site, "alarm.answered")
    assert [e["data"]["alarm"]["answer_session"]["id"] for e in announced] == [
        morning["id"], check["id"]]

    # a patrol in between the evening and the alarm, late too: the laptop had gone already
    between = upload(server, site, patrol([("cup", CUP)], FIRED - timedelta(hours=1),
                                          "before the alarm", other_room=False))
    shown = server.get(f"{site}/alarms/{alarm_id}", headers=H).json()
    assert shown["reference_session"]["id"] == between["id"]
    assert shown["answer"]["changes"] == [] or all(
        c["type"] == "unchanged" for c in shown["answer"]["changes"]), shown["answer"]
    assert len(events_of(url, site, "alarm.answered")) == 3

    # a late upload long before changes nothing about it: no new announcement
    upload(server, site, patrol([("cup", CUP), ("laptop", LAPTOP)],
                                EVENING - timedelta(days=3), "days before",
                                other_room=False))
    assert len(events_of(url, site, "alarm.answered")) == 3


def test_deleting_the_answering_patrol_answers_again(server: TestClient, site: str) -> None:
    """The answer of an alarm whose patrol is deleted: the next patrol after the alarm,
    or none (the alarm waits again, and the next patrol to come answers it)."""
    upload(server, site, patrol([("cup", CUP), ("laptop", LAPTOP)], EVENING, "evening",
                                other_room=False))
    alarm_id = server.post(f"{site}/alarms", json={"fired_at": rfc3339(FIRED)},
                           headers=H).json()["alarm"]["id"]
    check = upload(server, site, patrol([("cup", CUP)], FIRED + timedelta(minutes=10),
                                        "alarm check", other_room=False))
    morning = upload(server, site, patrol([], FIRED + timedelta(hours=12), "morning",
                                          other_room=False))

    def shown() -> dict[str, Any]:
        return server.get(f"{site}/alarms/{alarm_id}", headers=H).json()

    def delete(session: dict[str, Any]) -> None:
        r = server.delete(f"{site}/sessions/{session['id']}", headers=H)
        assert r.status_code == 202, r.text
        assert wait_for_job(server, r.json()["id"])["status"] == "succeeded"

    assert shown()["answer_session"]["id"] == check["id"]
    delete(check)  # the morning patrol is the first after the alarm now
    alarm = shown()
    assert alarm["status"] == "answered" and alarm["answer_session"]["id"] == morning["id"]
    assert alarm["answer"]["revised"] is True
    delete(morning)  # no patrol after the alarm is left: it waits again
    alarm = shown()
    assert (alarm["status"], alarm["answer"], alarm["answer_session"]) == ("waiting", None, None)
    again = upload(server, site, patrol([("cup", CUP)], FIRED + timedelta(hours=20), "again",
                                        other_room=False))
    alarm = shown()
    assert alarm["status"] == "answered" and alarm["answer_session"]["id"] == again["id"]
