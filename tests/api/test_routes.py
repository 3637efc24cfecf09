"""The read routes against the contract: objects, history, movability, diffs, changes,
alarms, the pose graph, health, and sites.

The module's world, on each backend, is one site with three processed patrols:

* ``s1`` (3 days ago): cup, laptop and book, all seen;
* ``s2`` (10 hours ago): the same view; the cup is there, laptop and book are gone, and
  a bottle stands where nothing stood;
* ``s3`` (2 hours ago): the robot looks at another room (a chair), so every object of the
  first room is ``unknown`` in it.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api.app import create_app
from app.db.database import Database
from app.db.migrate import head_revision, upgrade
from tests.conftest import ADMIN_HEADERS, make_settings, migrated_database, serve, wait_for_job
from tests.factories import manifest

H = ADMIN_HEADERS
SITE = "/api/v1/sites/home"
NOW = datetime.now(UTC).replace(microsecond=0)
CUP, LAPTOP, BOOK = [2.0, 0.0, 0.8], [2.5, 0.5, 0.8], [2.2, -0.5, 0.8]
BOTTLE, CHAIR = [3.0, -0.6, 0.8], [22.0, 20.0, 0.5]
PATROLS = {
    "s1": manifest(objects=[("cup", CUP), ("laptop", LAPTOP), ("book", BOOK)],
                   start=NOW - timedelta(days=3), name="s1"),
    "s2": manifest(objects=[("cup", CUP), ("bottle", BOTTLE)],
                   start=NOW - timedelta(hours=10), name="s2"),
    "s3": manifest(objects=[("chair", CHAIR)], camera_at=[20.0, 20.0, 1.1],
                   start=NOW - timedelta(hours=2), name="s3"),
}


def rfc3339(when: datetime) -> str:
    return when.astimezone(UTC).isoformat().replace("+00:00", "Z")


def upload(client: TestClient, doc: dict[str, Any], site: str = SITE) -> dict[str, Any]:
    r = client.post(f"{site}/sessions", json=doc, headers=H)
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job"]["id"])
    assert job["status"] == "succeeded", job
    return r.json()["session"]


def assert_problem(r: Any, status: int, location: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert {"type", "title", "status", "detail"} <= set(doc), doc
    assert doc["status"] == status
    if location is not None:
        assert location in doc["detail"], doc
        assert location in [e["location"] for e in doc["errors"]], doc
    return doc


@dataclass
class World:
    client: TestClient
    sessions: dict[str, dict[str, Any]]
    objects: dict[str, dict[str, Any]]  # by label; "book" is the first book

    def id(self, name: str) -> str:
        return str(self.sessions[name]["id"])

    def diff(self, a: str, b: str) -> dict[str, Any]:
        r = self.client.get(f"{SITE}/diff", params={"from": self.id(a), "to": self.id(b)},
                            headers=H)
        assert r.status_code == 200, r.text
        return r.json()  # type: ignore[no-any-return]


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
           postgres_available: bool) -> Iterator[TestClient]:
    """One app and database per backend for the module; tests use sites of their own."""
    tmp = tmp_path_factory.mktemp(f"routes-{request.param}")
    with migrated_database(request.param, tmp, postgres_available) as url, serve(tmp, url) as c:
        yield c


@pytest.fixture(scope="module")
def world(server: TestClient) -> World:
    r = server.put(SITE, json={"name": "Home"}, headers=H)
    assert r.status_code == 201, r.text
    sessions = {name: upload(server, doc) for name, doc in PATROLS.items()}
    listed = server.get(f"{SITE}/objects", headers=H).json()
    by_label = {o["label"]: o for o in listed}
    assert len(by_label) == len(listed), listed
    return World(server, sessions, by_label)


def site_names(client: TestClient) -> list[str]:
    return [s["id"] for s in client.get("/api/v1/sites", headers=H).json()]


@pytest.fixture
def site(server: TestClient) -> str:
    """A fresh, empty site: its URL."""
    slug = f"t-{uuid.uuid4().hex[:12]}"
    r = server.put(f"/api/v1/sites/{slug}", json={"name": "Test"}, headers=H)
    assert r.status_code == 201, r.text
    return f"/api/v1/sites/{slug}"


def change_set(doc: dict[str, Any]) -> set[tuple[str, str, str]]:
    return {(c["type"], c["label"], c["object_id"]) for c in doc["changes"]}


# ---------------------------------------------------------------- sessions and objects


def test_sessions_oldest_first(world: World) -> None:
    r = world.client.get(f"{SITE}/sessions", headers=H)
    assert r.status_code == 200
    listed = r.json()
    assert [s["name"] for s in listed] == ["s1", "s2", "s3"]
    for s in listed:
        assert {"id", "name", "started_at", "ended_at", "status"} <= set(s)
        assert s["status"] == "processed"
        assert s["started_at"].endswith("Z") and s["ended_at"].endswith("Z")
        datetime.fromisoformat(s["started_at"])
    one = world.client.get(f"{SITE}/sessions/{world.id('s2')}", headers=H).json()
    assert one["id"] == world.id("s2")
    assert one["job"]["status"] == "succeeded"


def test_objects_list_fields(world: World) -> None:
    r = world.client.get(f"{SITE}/objects", headers=H)
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/json"
    objects = r.json()
    assert sorted(o["label"] for o in objects) == ["book", "bottle", "chair", "cup", "laptop"]
    for o in objects:
        assert isinstance(o["id"], str) and o["id"]
        assert isinstance(o["label"], str)
        for key in ("position", "size"):
            assert len(o[key]) == 3 and all(isinstance(v, float | int) for v in o[key])
        assert all(v > 0 for v in o["size"])
        assert isinstance(o["yaw"], float | int)
        assert 0.0 <= o["probability"] <= 1.0
        assert o["state"] in ("active", "inactive", "unknown")
    assert len({o["id"] for o in objects}) == len(objects)
    by_label = world.objects
    for label, where in (("cup", CUP), ("laptop", LAPTOP), ("book", BOOK), ("bottle", BOTTLE),
                         ("chair", CHAIR)):
        assert by_label[label]["position"] == pytest.approx(where, abs=0.05), label
        assert by_label[label]["size"] == pytest.approx([0.1, 0.1, 0.1], abs=0.02), label
    # the latest session looked at the other room only
    assert by_label["chair"]["state"] == "active"
    for label in ("cup", "laptop", "book", "bottle"):
        assert by_label[label]["state"] == "unknown", by_label[label]
    # the cup was seen every time it could be: likelier to be there than the laptop
    assert by_label["cup"]["probability"] > by_label["laptop"]["probability"]


def test_objects_filters(world: World) -> None:
    client = world.client
    cups = client.get(f"{SITE}/objects", params={"label": "cup"}, headers=H).json()
    assert [o["label"] for o in cups] == ["cup"]
    assert client.get(f"{SITE}/objects", params={"label": "piano"}, headers=H).json() == []
    everything = client.get(f"{SITE}/objects", headers=H).json()
    present = client.get(f"{SITE}/objects", params={"present": "true"}, headers=H).json()
    absent = client.get(f"{SITE}/objects", params={"present": "false"}, headers=H).json()
    assert sorted(o["id"] for o in present + absent) == sorted(o["id"] for o in everything)
    assert world.objects["laptop"]["id"] in {o["id"] for o in absent}
    assert world.objects["cup"]["id"] in {o["id"] for o in present}
    assert_problem(client.get(f"{SITE}/objects", params={"present": "perhaps"}, headers=H),
                   422, "query.present")
    assert_problem(client.get(f"{SITE}/objects", params={"label": "c\x00up"}, headers=H),
                   422, "query.label")


def history(world: World, label: str) -> list[tuple[str, str]]:
    r = world.client.get(f"{SITE}/objects/{world.objects[label]['id']}", headers=H)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["id"] == world.objects[label]["id"]
    assert doc["label"] == label
    for entry in doc["history"]:
        assert {"session", "state", "probability", "position"} <= set(entry)
        assert {"id", "name", "started_at"} <= set(entry["session"])
        assert 0.0 <= entry["probability"] <= 1.0
        assert len(entry["position"]) == 3
    return [(e["session"]["name"], e["state"]) for e in doc["history"]]


def test_object_history_per_session(world: World) -> None:
    assert history(world, "cup") == [("s1", "active"), ("s2", "active"), ("s3", "unknown")]
    assert history(world, "laptop") == [("s1", "active"), ("s2", "inactive"),
                                        ("s3", "unknown")]
    assert history(world, "bottle") == [("s2", "active"), ("s3", "unknown")]
    assert history(world, "chair") == [("s3", "active")]
    doc = world.client.get(f"{SITE}/objects/{world.objects['cup']['id']}", headers=H).json()
    by_session = {e["session"]["name"]: e for e in doc["history"]}
    assert by_session["s1"]["session"]["id"] == world.id("s1")
    # seen again in s2: likelier; unknown in s3: nothing learnt, the value carries over
    assert by_session["s2"]["probability"] > by_session["s1"]["probability"]
    assert by_session["s3"]["probability"] == by_session["s2"]["probability"]
    assert by_session["s3"]["position"] == pytest.approx(CUP, abs=0.05)
    assert doc["probability"] == by_session["s3"]["probability"]
    laptop = world.client.get(f"{SITE}/objects/{world.objects['laptop']['id']}",
                              headers=H).json()
    probs = [e["probability"] for e in laptop["history"]]
    assert probs[1] < probs[0]  # missed where it should have been seen
    assert laptop["probability"] == probs[-1]


@pytest.mark.parametrize("object_id", ["999999", "abc", "0", "-1", "1" * 30, "１", "01", "+1",
                                       " 1", "1.0"])
def test_object_not_found(world: World, object_id: str) -> None:
    assert_problem(world.client.get(f"{SITE}/objects/{object_id}", headers=H), 404)


def test_movability(world: World) -> None:
    r = world.client.get(f"{SITE}/movability", headers=H)
    assert r.status_code == 200
    rows = r.json()
    assert {m["label"] for m in rows} == {"cup", "laptop", "book", "bottle", "chair"}
    for m in rows:
        assert set(m) >= {"label", "movability", "objects"}
        assert 0.0 <= m["movability"] <= 1.0
        assert m["objects"] == 1
    by_label = {m["label"]: m for m in rows}
    assert by_label["laptop"]["movability"] > by_label["cup"]["movability"]

    hist = world.client.get(f"{SITE}/movability/history", headers=H).json()
    assert [h["session"]["name"] for h in hist] == ["s1", "s2", "s3"]
    assert [h["session"]["id"] for h in hist] == [world.id(n) for n in ("s1", "s2", "s3")]
    first = {c["label"]: c for c in hist[0]["classes"]}
    assert set(first) == {"cup", "laptop", "book"}
    last = {c["label"]: c for c in hist[-1]["classes"]}
    assert last == by_label


# ---------------------------------------------------------------- diffs


def test_diff_document_shape(world: World) -> None:
    d = world.diff("s1", "s2")
    assert d["site"] == "home"
    assert d["from"] == {"id": world.id("s1"), "name": "s1",
                         "started_at": world.sessions["s1"]["started_at"]}
    assert d["to"]["id"] == world.id("s2")
    assert set(d["counts"]) == {"new", "missing", "moved", "unobserved", "unchanged"}
    for change in d["changes"]:
        assert change["type"] in ("new", "missing", "moved", "unobserved")
        assert {"object_id", "label", "before", "after", "probability"} <= set(change)
        for side in ("before", "after"):
            if change[side] is not None:
                assert set(change[side]) >= {"position", "size", "yaw"}
        assert (change["before"] is None) == (change["type"] == "new")
        assert (change["after"] is None) == (change["type"] in ("missing", "unobserved"))
    for kind, n in d["counts"].items():
        if kind != "unchanged":
            assert n == sum(c["type"] == kind for c in d["changes"])


def test_diff_forward(world: World) -> None:
    o = world.objects
    d = world.diff("s1", "s2")
    assert change_set(d) == {("missing", "laptop", o["laptop"]["id"]),
                             ("missing", "book", o["book"]["id"]),
                             ("new", "bottle", o["bottle"]["id"])}
    laptop = next(c for c in d["changes"] if c["label"] == "laptop")
    assert laptop["before"]["position"] == pytest.approx(LAPTOP, abs=0.05)
    assert laptop["after"] is None
    bottle = next(c for c in d["changes"] if c["label"] == "bottle")
    assert bottle["before"] is None
    assert bottle["after"]["position"] == pytest.approx(BOTTLE, abs=0.05)
    assert d["counts"] == {"new": 1, "missing": 2, "moved": 0, "unobserved": 0, "unchanged": 1}
    # the robot was in the other room during s3: the first room is unobserved, never missing
    d = world.diff("s2", "s3")
    assert change_set(d) == {("unobserved", "cup", o["cup"]["id"]),
                             ("unobserved", "bottle", o["bottle"]["id"]),
                             ("new", "chair", o["chair"]["id"])}
    d = world.diff("s1", "s3")
    assert d["counts"]["missing"] == 0
    assert {c["label"] for c in d["changes"] if c["type"] == "unobserved"} == {
        "cup", "laptop", "book"}


def test_diff_backward(world: World) -> None:
    """s2 -> s1, back in time: the cup is unchanged, nothing moved."""
    d = world.diff("s2", "s1")
    assert d["from"]["id"] == world.id("s2") and d["to"]["id"] == world.id("s1")
    assert d["counts"]["unchanged"] == 1  # the cup
    assert d["counts"]["moved"] == 0
    assert "cup" not in {c["label"] for c in d["changes"]}


def test_diff_backward_reports_missing_where_to_looked(world: World) -> None:
    """s2 -> s1: the bottle's place was in s1's view and it was not there: missing."""
    d = world.diff("s2", "s1")
    assert ("missing", "bottle", world.objects["bottle"]["id"]) in change_set(d)


def test_diff_backward_reports_what_was_there_as_new(world: World) -> None:
    """s2 -> s1: laptop and book are present after s1 and were not after s2: `new`."""
    o = world.objects
    d = world.diff("s2", "s1")
    assert {("new", "laptop", o["laptop"]["id"]), ("new", "book", o["book"]["id"])} \
        <= change_set(d)


def test_diff_backward_never_calls_unobserved_missing(world: World) -> None:
    """s3 -> s1: the chair's room was not in view during s1: unobserved, not missing."""
    d = world.diff("s3", "s1")
    assert ("unobserved", "chair", world.objects["chair"]["id"]) in change_set(d)
    assert "chair" not in {c["label"] for c in d["changes"] if c["type"] == "missing"}


@pytest.mark.parametrize("name", ["s1", "s2", "s3"])
def test_diff_with_itself_is_empty(world: World, name: str) -> None:
    d = world.diff(name, name)
    assert d["counts"]["new"] == d["counts"]["missing"] == d["counts"]["moved"] == 0
    assert [c for c in d["changes"] if c["type"] in ("new", "missing", "moved")] == []
    assert d["from"]["id"] == d["to"]["id"] == world.id(name)


def test_diff_errors(world: World) -> None:
    client = world.client
    assert_problem(client.get(f"{SITE}/diff", params={"from": world.id("s1")}, headers=H),
                   422, "query.to")
    assert_problem(client.get(f"{SITE}/diff", params={"to": world.id("s1")}, headers=H),
                   422, "query.from")
    assert_problem(client.get(f"{SITE}/diff", params={"from": "nope", "to": world.id("s1")},
                              headers=H), 404)
    assert_problem(client.get(f"{SITE}/diff", params={"from": "a\x00b", "to": world.id("s1")},
                              headers=H), 422, "query.from")


def test_reappearing_object_is_new_again(server: TestClient, site: str) -> None:
    """Gone in one patrol, back in the next: present after `to`, not after `from`."""
    start = NOW - timedelta(days=3)
    gone_back = [("cup", CUP), ("laptop", LAPTOP)]
    s1 = upload(server, manifest(objects=gone_back, start=start, name="1"), site)
    s2 = upload(server, manifest(objects=[("cup", CUP)], start=start + timedelta(days=1),
                                 name="2"), site)
    s3 = upload(server, manifest(objects=gone_back, start=start + timedelta(days=2),
                                 name="3"), site)

    def diff(a: dict[str, Any], b: dict[str, Any]) -> set[tuple[str, str]]:
        d = server.get(f"{site}/diff", params={"from": a["id"], "to": b["id"]},
                       headers=H).json()
        return {(c["type"], c["label"]) for c in d["changes"]}

    assert diff(s1, s2) == {("missing", "laptop")}
    assert diff(s1, s3) == set()
    assert diff(s3, s2) == {("missing", "laptop")}
    assert diff(s2, s3) == {("new", "laptop")}


def test_a_move_found_a_session_late_is_one_object(server: TestClient, site: str) -> None:
    """Two books; one is moved to another room, which the next patrol sees (a new book)
    while it does not look at the first room; the patrol after sees the book's old place
    empty. The two rows are one book that moved: the young one is merged into the old one,
    gone from the object list, and the diffs say so."""
    start = NOW - timedelta(days=3)
    other_book, away = [2.3, 0.6, 0.8], [22.2, 20.2, 0.8]
    room = [("cup", CUP), ("book", BOOK), ("book", other_book)]
    s1 = upload(server, manifest(objects=room, start=start, name="1"), site)
    s2 = upload(server, manifest(objects=[("chair", CHAIR), ("book", away)],
                                 camera_at=[20.0, 20.0, 1.1], start=start + timedelta(days=1),
                                 name="2"), site)
    s3 = upload(server, manifest(objects=[("cup", CUP), ("book", other_book)],
                                 start=start + timedelta(days=2), name="3"), site)
    s4 = upload(server, manifest(objects=[("chair", CHAIR), ("book", away)],
                                 camera_at=[20.0, 20.0, 1.1], start=start + timedelta(days=3),
                                 name="4"), site)

    def diff(a: dict[str, Any], b: dict[str, Any]) -> set[tuple[str, str]]:
        d = server.get(f"{site}/diff", params={"from": a["id"], "to": b["id"]},
                       headers=H).json()
        return {(c["type"], c["label"]) for c in d["changes"]}

    assert ("new", "book") in diff(s1, s2)
    # s3 saw the old place empty, not the new one: missing, as the contract says
    assert diff(s1, s3) == {("missing", "book")}
    assert diff(s1, s4) == {("moved", "book"), ("unobserved", "book"), ("unobserved", "cup"),
                            ("new", "chair")}  # the other book and the cup: first room
    # between sessions that both knew the book at its new place, nothing of it changed:
    # the one book ``unobserved`` is the book of the room the ``to`` session did not see
    for a, b in [(s2, s3), (s3, s2), (s2, s4), (s4, s2), (s3, s4), (s4, s3)]:
        book = {kind for kind, label in diff(a, b) if label == "book"}
        assert book == {"unobserved"}, (a["name"], b["name"], book)
    assert diff(s2, s4) == {("unobserved", "book"), ("unobserved", "cup")}  # first room
    books = [o for o in server.get(f"{site}/objects", headers=H).json()
             if o["label"] == "book"]
    assert len(books) == 2
    moved = next(o for o in books if o["position"][0] > 20)
    mapped = [o["id"] for o in server.get(f"{site}/objects", headers=H).json()]
    young = next(str(n) for n in range(1, 20) if str(n) not in mapped
                 and server.get(f"{site}/objects/{n}", headers=H).status_code == 200
                 and server.get(f"{site}/objects/{n}", headers=H).json()["label"] == "book")
    detail = server.get(f"{site}/objects/{young}", headers=H).json()
    assert detail["merged_into"] == moved["id"] and detail["present"] is False
    old = server.get(f"{site}/objects/{moved['id']}", headers=H).json()
    assert old.get("merged_into") is None
    # its history: in session 2 it was at its new place (as the young row), moved there
    by_name = {h["session"]["name"]: h for h in old["history"]}
    assert by_name["2"]["state"] == "active" and by_name["2"]["merged_from"] == young
    assert by_name["2"]["moved"] is True and by_name["2"]["position"][0] > 20
    assert by_name["1"]["position"][0] < 20 and "merged_from" not in by_name["1"]
    assert by_name["4"]["state"] == "active" and "merged_from" not in by_name["4"]
    movability = server.get(f"{site}/movability", headers=H).json()
    assert next(m for m in movability if m["label"] == "book")["objects"] == 2


def test_a_late_move_shows_once_in_the_objects_history(server: TestClient, site: str) -> None:
    """As above, but the patrol that finds the old place empty also sees the book at its
    new place: the history shows the move where the book was first seen there (the young
    row's sighting, ``merged_from``), not a second time at the merge."""
    start = NOW - timedelta(days=3)
    other_book, away = [2.3, 0.6, 0.8], [22.2, 20.2, 0.8]
    upload(server, manifest(objects=[("cup", CUP), ("book", BOOK), ("book", other_book)],
                            start=start, name="1"), site)
    upload(server, manifest(objects=[("chair", CHAIR), ("book", away)],
                            camera_at=[20.0, 20.0, 1.1], start=start + timedelta(days=1),
                            name="2"), site)
    both = manifest(objects=[("cup", CUP), ("book", other_book)],
                    start=start + timedelta(days=2), name="3")
    there = manifest(objects=[("chair", CHAIR), ("book", away)], camera_at=[20.0, 20.0, 1.1],
                     start=start + timedelta(days=2))
    both["frames"] += [{**f, "t": f["t"] + 10.0} for f in there["frames"]]
    both["ended_at"] = (start + timedelta(days=2, seconds=30)).isoformat().replace(
        "+00:00", "Z")
    upload(server, both, site)
    books = [o for o in server.get(f"{site}/objects", headers=H).json() if o["label"] == "book"]
    moved = next(o for o in books if o["position"][0] > 20)
    history = server.get(f"{site}/objects/{moved['id']}", headers=H).json()["history"]
    by_name = {h["session"]["name"]: h for h in history}
    assert by_name["2"]["moved"] is True and "merged_from" in by_name["2"]
    assert by_name["3"]["state"] == "active" and by_name["3"]["moved"] is False
    assert [h["session"]["name"] for h in history if h["moved"]] == ["2"]


# ---------------------------------------------------------------- changes?since=


SINCE = [
    ("rfc3339-between-s2-and-s3", lambda: rfc3339(NOW - timedelta(hours=9)), "s2"),
    ("rfc3339-offset", lambda: (NOW - timedelta(hours=9)).astimezone(
        timezone(timedelta(hours=2))).isoformat(), "s2"),
    ("rfc3339-between-s1-and-s2", lambda: rfc3339(NOW - timedelta(hours=11)), "s1"),
    ("rfc3339-before-everything", lambda: "2020-01-01T00:00:00Z", "s1"),
    ("P1D", lambda: "P1D", "s1"),
    ("PT6H", lambda: "PT6H", "s2"),
    ("PT9H", lambda: "PT9H", "s2"),
    ("yesterday", lambda: "yesterday", "s1"),
]


@pytest.mark.parametrize(("since", "expected_from"), [c[1:] for c in SINCE],
                         ids=[c[0] for c in SINCE])
def test_changes_since(world: World, since: Any, expected_from: str) -> None:
    r = world.client.get(f"{SITE}/changes", params={"since": since()}, headers=H)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["from"]["id"] == world.id(expected_from)
    assert d["to"]["id"] == world.id("s3")
    expected = world.diff(expected_from, "s3")
    assert d["changes"] == expected["changes"]
    assert d["counts"] == expected["counts"]


@pytest.mark.parametrize("since", ["last tuesday", "P1X", "2026-13-01T00:00:00Z",
                                   "2026-12-01T00:00:00", "tomorrow-ish", " "])
def test_changes_since_invalid(world: World, since: str) -> None:
    r = world.client.get(f"{SITE}/changes", params={"since": since}, headers=H)
    doc = assert_problem(r, 422)
    assert [e["location"] for e in doc["errors"]] == ["query.since"]
    assert "since" in doc["detail"]


def test_changes_since_missing(world: World) -> None:
    assert_problem(world.client.get(f"{SITE}/changes", headers=H), 422, "query.since")


def test_changes_without_sessions(server: TestClient, site: str) -> None:
    r = server.get(f"{site}/changes", params={"since": "P1D"}, headers=H)
    assert 400 <= r.status_code < 500
    assert_problem(r, r.status_code)


# ---------------------------------------------------------------- pose graph


def test_pose_graph(world: World) -> None:
    r = world.client.get(f"{SITE}/graph", headers=H)
    assert r.status_code == 200, r.text
    g = r.json()
    assert g["site"] == "home"
    frames = {name: len(doc["frames"]) for name, doc in PATROLS.items()}
    assert len(g["poses"]) == sum(frames.values())
    ids = [p["id"] for p in g["poses"]]
    assert len(set(ids)) == len(ids)
    session_of = {p["id"]: p["session_id"] for p in g["poses"]}
    assert set(session_of.values()) == {world.id(n) for n in PATROLS}
    for pose in g["poses"]:
        assert len(pose["position"]) == 3
        assert sum(v * v for v in pose["orientation"]) == pytest.approx(1.0, abs=1e-3)
    # pose-pose edges: consecutive poses of one session, none across sessions
    assert len(g["pose_pose_edges"]) == sum(n - 1 for n in frames.values())
    for a, b in g["pose_pose_edges"]:
        assert session_of[a] == session_of[b]
    # pose-object edges: every object seen from some pose, every edge names real things
    object_ids = {o["id"] for o in g["objects"]}
    assert object_ids == {o["id"] for o in world.client.get(f"{SITE}/objects",
                                                            headers=H).json()}
    assert g["pose_object_edges"]
    for edge in g["pose_object_edges"]:
        assert edge["pose"] in session_of
        assert edge["object_id"] in object_ids
    assert {e["object_id"] for e in g["pose_object_edges"]} == object_ids
    seen_in = {label: {session_of[e["pose"]] for e in g["pose_object_edges"]
                       if e["object_id"] == world.objects[label]["id"]}
               for label in world.objects}
    assert seen_in["chair"] == {world.id("s3")}
    assert seen_in["cup"] == {world.id("s1"), world.id("s2")}
    assert seen_in["laptop"] == {world.id("s1")}

    one = world.client.get(f"{SITE}/graph", params={"session": world.id("s2")}, headers=H)
    assert one.status_code == 200
    poses = one.json()["poses"]
    assert len(poses) == frames["s2"]
    assert {p["session_id"] for p in poses} == {world.id("s2")}
    assert len(one.json()["pose_pose_edges"]) == frames["s2"] - 1
    assert_problem(world.client.get(f"{SITE}/graph", params={"session": "nope"}, headers=H),
                   404)


# ---------------------------------------------------------------- alarms


def test_alarm_waits_for_its_patrol_then_is_answered(server: TestClient, site: str) -> None:
    client = server
    start = NOW - timedelta(days=2)
    first = upload(client, manifest(objects=[("cup", CUP), ("laptop", LAPTOP)], start=start,
                                    name="before"), site)
    fired = start + timedelta(hours=3)
    r = client.post(f"{site}/alarms", headers=H,
                    json={"fired_at": rfc3339(fired), "source": "door", "kind": "intrusion",
                          "details": {"zone": 2}})
    assert r.status_code == 202, r.text
    alarm = r.json()["alarm"]
    assert r.headers["location"] == f"{site}/alarms/{alarm['id']}"
    assert alarm["status"] == "waiting"
    assert alarm["reference_session"]["id"] == first["id"]
    assert alarm.get("answer") is None
    shown = client.get(f"{site}/alarms/{alarm['id']}", headers=H).json()
    assert shown["status"] == "waiting" and shown["answer"] is None

    patrol = upload(client, manifest(objects=[("cup", CUP)], start=fired + timedelta(hours=1),
                                     name="patrol"), site)
    shown = client.get(f"{site}/alarms/{alarm['id']}", headers=H).json()
    assert shown["status"] == "answered", shown
    assert shown["reference_session"]["id"] == first["id"]
    answer = shown["answer"]
    expected = client.get(f"{site}/diff", params={"from": first["id"], "to": patrol["id"]},
                          headers=H).json()
    assert answer["from"]["id"] == first["id"]
    assert answer["to"]["id"] == patrol["id"]
    # the diff document, ranked by surprise, each change with its score and landmark
    def key(c: dict[str, Any]) -> str:
        return str(c["object_id"])

    assert sorted(({k: v for k, v in c.items() if k not in ("surprise", "near")}
                   for c in answer["changes"]), key=key) == sorted(expected["changes"], key=key)
    assert answer["counts"] == expected["counts"]
    assert [(c["type"], c["label"]) for c in answer["changes"]] == [("missing", "laptop")]
    assert shown["source"] == "door" and shown["kind"] == "intrusion"
    assert shown["details"] == {"zone": 2}
    listed = client.get(f"{site}/alarms", headers=H).json()
    assert [a["id"] for a in listed] == [alarm["id"]]
    assert listed[0]["status"] == "answered"


def test_alarm_after_the_patrol_is_answered_at_once(server: TestClient, site: str) -> None:
    start = NOW - timedelta(days=2)
    first = upload(server, manifest(objects=[("cup", CUP)], start=start, name="a"), site)
    second = upload(server, manifest(objects=[("cup", CUP)], start=start + timedelta(hours=5),
                                     name="b"), site)
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(start + timedelta(hours=2))},
                    headers=H)
    assert r.status_code == 202, r.text
    alarm = r.json()["alarm"]
    assert alarm["status"] == "answered"
    assert alarm["reference_session"]["id"] == first["id"]
    assert alarm["answer"]["to"]["id"] == second["id"]


def test_alarm_before_any_session_waits(server: TestClient, site: str) -> None:
    r = server.post(f"{site}/alarms", json={"fired_at": rfc3339(NOW)}, headers=H)
    assert r.status_code == 202, r.text
    assert r.json()["alarm"]["status"] == "waiting"
    assert r.json()["alarm"]["reference_session"] is None


@pytest.mark.parametrize("how", ["header", "event_id"])
def test_alarm_idempotency(server: TestClient, site: str, how: str) -> None:
    client = server
    body: dict[str, Any] = {"fired_at": "2026-12-01T12:00:00Z", "source": "pir"}
    headers = dict(H)
    if how == "header":
        headers["Idempotency-Key"] = "alarm-42"
    else:
        body["event_id"] = "ha-event-42"
    first = client.post(f"{site}/alarms", json=body, headers=headers)
    again = client.post(f"{site}/alarms", json=body, headers=headers)
    assert first.status_code == again.status_code == 202, (first.text, again.text)
    assert again.json()["alarm"]["id"] == first.json()["alarm"]["id"]
    assert "idempotent-replayed" not in first.headers
    assert again.headers["idempotent-replayed"] == "true"
    assert len(client.get(f"{site}/alarms", headers=H).json()) == 1
    # another key is another alarm; no key at all always is
    other = dict(body, event_id="ha-event-43") if how == "event_id" else body
    other_headers = {**H, "Idempotency-Key": "alarm-43"} if how == "header" else headers
    third = client.post(f"{site}/alarms", json=other, headers=other_headers)
    assert third.status_code == 202
    assert third.json()["alarm"]["id"] != first.json()["alarm"]["id"]
    plain = {"fired_at": "2026-12-01T12:00:00Z"}
    ids = {client.post(f"{site}/alarms", json=plain, headers=H).json()["alarm"]["id"]
           for _ in range(2)}
    assert len(ids) == 2
    assert len(client.get(f"{site}/alarms", headers=H).json()) == 4


@pytest.mark.parametrize("how", ["header", "event_id"])
def test_alarm_empty_key_is_no_key(server: TestClient, site: str, how: str) -> None:
    body: dict[str, Any] = {"fired_at": "2026-12-01T12:00:00Z"}
    headers = dict(H)
    if how == "header":
        headers["Idempotency-Key"] = ""
    else:
        body["event_id"] = ""
    answers = [server.post(f"{site}/alarms", json=body, headers=headers) for _ in range(2)]
    assert [r.status_code for r in answers] == [202, 202], [r.text for r in answers]
    assert answers[0].json()["alarm"]["id"] != answers[1].json()["alarm"]["id"]


def test_alarm_keys_are_per_site(server: TestClient, site: str) -> None:
    other = f"/api/v1/sites/t-{uuid.uuid4().hex[:12]}"
    assert server.put(other, json={"name": "Other"}, headers=H).status_code == 201
    body = {"fired_at": "2026-12-01T12:00:00Z", "event_id": "same-event"}
    one = server.post(f"{site}/alarms", json=body, headers=H).json()["alarm"]
    two = server.post(f"{other}/alarms", json=body, headers=H).json()["alarm"]
    assert one["id"] != two["id"]


@pytest.mark.parametrize(("body", "location"), [
    ({}, "body.fired_at"),
    ({"fired_at": "2026-12-01T12:00:00"}, "body.fired_at"),
    ({"fired_at": "soon"}, "body.fired_at"),
    ({"fired_at": "2026-12-01T12:00:00Z", "details": [1, 2]}, "body.details"),
    ({"fired_at": "2026-12-01T12:00:00Z", "source": "x" * 201}, "body.source"),
    ({"fired_at": "2026-12-01T12:00:00Z", "kind": "a\x00b"}, "body.kind"),
    ({"fired_at": "2026-12-01T12:00:00Z", "details": {"note": "a\x00b"}}, "body.details"),
    ({"fired_at": "2026-12-01T12:00:00Z", "details": {"n": 10**30}}, "body.details"),
    ({"fired_at": "0001-01-01T00:00:00+01:00"}, "body.fired_at"),
    ({"fired_at": "9999-12-31T23:59:59-01:00"}, "body.fired_at"),
])
def test_alarm_invalid(server: TestClient, site: str, body: dict[str, Any],
                       location: str) -> None:
    assert_problem(server.post(f"{site}/alarms", json=body, headers=H), 422, location)
    assert server.get(f"{site}/alarms", headers=H).json() == []


# Bodies the stdlib JSON parser accepts and that cannot be stored alike on both databases
# (PostgreSQL refuses NaN in JSON and lone surrogates in text; orjson cannot write them).
@pytest.mark.parametrize(("raw", "location"), [
    (b'{"fired_at": "2026-12-01T12:00:00Z", "details": {"x": NaN}}', "body.details"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "details": {"x": -Infinity}}', "body.details"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "details": {"x": 1e999}}', "body.details"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "details": {"x": "\\ud800"}}', "body.details"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "details": {"\\udc00": 1}}', "body.details"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "source": "\\udc00"}', "body.source"),
    (b'{"fired_at": "2026-12-01T12:00:00Z", "event_id": "\\ud800x"}', "body.event_id"),
])
def test_alarm_unstorable(server: TestClient, site: str, raw: bytes, location: str) -> None:
    r = server.post(f"{site}/alarms", content=raw,
                    headers={**H, "Content-Type": "application/json"})
    assert_problem(r, 422, location)
    assert server.get(f"{site}/alarms", headers=H).json() == []


@pytest.mark.parametrize(("raw", "location"), [
    (b'{"name": "\\ud800"}', "body.name"),
    (b'{"name": NaN}', "body.name"),
    (b'{"name": "x", "move_threshold": NaN}', "body.move_threshold"),
    (b'{"name": "x", "move_threshold": Infinity}', "body.move_threshold"),
])
def test_site_body_unstorable(server: TestClient, raw: bytes, location: str) -> None:
    slug = f"bad-{uuid.uuid4().hex[:8]}"
    r = server.put(f"/api/v1/sites/{slug}", content=raw,
                   headers={**H, "Content-Type": "application/json"})
    assert_problem(r, 422, location)
    assert slug not in site_names(server)


def test_site_body_unknown_key_is_ignored(server: TestClient) -> None:
    slug = f"ok-{uuid.uuid4().hex[:8]}"
    r = server.put(f"/api/v1/sites/{slug}", content=b'{"name": "x", "\\udc00": 1}',
                   headers={**H, "Content-Type": "application/json"})
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "x"


def test_alarm_not_found(server: TestClient, site: str) -> None:
    assert_problem(server.get(f"{site}/alarms/nope", headers=H), 404)
    assert_problem(server.get(f"{site}/alarms/a%00b", headers=H), 422, "path")


# ---------------------------------------------------------------- health and sites


def test_health(server: TestClient) -> None:
    r = server.get("/healthz")
    assert r.status_code == 200
    assert r.json() == {"status": "ok"}
    r = server.get("/readyz")
    assert r.status_code == 200, r.text
    database: Database = server.app.state.database  # type: ignore[attr-defined]
    expected = head_revision(database.engine.url.render_as_string(hide_password=False))
    assert r.json() == {"status": "ready", "schema": expected}


def test_put_site_is_idempotent(server: TestClient) -> None:
    slug = f"home-{uuid.uuid4().hex[:8]}"
    url = f"/api/v1/sites/{slug}"
    body = {"name": "Home", "move_threshold": 0.25}
    first = server.put(url, json=body, headers=H)
    assert first.status_code == 201, first.text
    assert first.json()["id"] == slug and first.json()["name"] == "Home"
    assert first.json()["move_threshold"] == 0.25
    again = server.put(url, json=body, headers=H)
    assert again.status_code == 200, again.text
    assert again.json() == first.json()
    # "returns it as it is": a different body does not change it
    changed = server.put(url, json={"name": "Other"}, headers=H)
    assert changed.status_code == 200
    assert changed.json() == first.json()
    assert server.get(url, headers=H).json() == first.json()
    assert site_names(server).count(slug) == 1
    default = server.put(f"{url}-2", json={"name": "O"}, headers=H).json()
    assert default["move_threshold"] == 0.3


@pytest.mark.parametrize("slug", ["Home", "HOME", "a" * 64, "a_b", "a.b", "caf%C3%A9",
                                  "a%20b", "a%00"])
def test_bad_slug(server: TestClient, slug: str) -> None:
    before = site_names(server)
    r = server.put(f"/api/v1/sites/{slug}", json={"name": "x"}, headers=H)
    doc = assert_problem(r, 422)
    assert doc["errors"][0]["location"] in ("path.site", "path")
    assert doc["errors"][0]["location"] in doc["detail"]
    assert site_names(server) == before


@pytest.mark.parametrize("slug", ["a", "0", "-", "a" * 63, "my-home-2"])
def test_good_slug(tmp_path: Path, sqlite_url: str, slug: str) -> None:
    upgrade(sqlite_url)
    database = Database.connect(sqlite_url)
    try:
        app = create_app(make_settings(tmp_path, sqlite_url, in_process_worker=False), database)
        with TestClient(app) as client:
            r = client.put(f"/api/v1/sites/{slug}", json={"name": "x"}, headers=H)
            assert r.status_code == 201, r.text
            assert r.json()["id"] == slug
            assert client.get(f"/api/v1/sites/{slug}", headers=H).json()["id"] == slug
    finally:
        database.dispose()


@pytest.mark.parametrize(("body", "location"), [
    ({}, "body.name"),
    ({"name": ""}, "body.name"),
    ({"name": 3}, "body.name"),
    ({"name": "x" * 201}, "body.name"),
    ({"name": "a\x00b"}, "body.name"),
    ({"name": "x", "move_threshold": 0}, "body.move_threshold"),
    ({"name": "x", "move_threshold": -1}, "body.move_threshold"),
    ({"name": "x", "move_threshold": "far"}, "body.move_threshold"),
])
def test_bad_site_body(server: TestClient, body: dict[str, Any], location: str) -> None:
    slug = f"bad-{uuid.uuid4().hex[:8]}"
    assert_problem(server.put(f"/api/v1/sites/{slug}", json=body, headers=H), 422, location)
    assert slug not in site_names(server)


def test_unknown_site_and_method(server: TestClient) -> None:
    assert_problem(server.get("/api/v1/sites/nowhere/objects", headers=H), 404)
    assert_problem(server.get("/api/v1/nothing-here", headers=H), 404)
    assert_problem(server.delete("/api/v1/sites/nowhere", headers=H), 405)
