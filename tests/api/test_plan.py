"""The diff as a picture (``/diff.svg``, ``/changes.svg``): well-formed SVG whose marked
objects are exactly the diff document's changes, over real HTTP on SQLite and PostgreSQL."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi.testclient import TestClient

from tests.conftest import ADMIN_HEADERS, wait_for_job
from tests.factories import manifest

API = "/api/v1/sites/plan-home"
START = datetime(2026, 12, 1, 8, tzinfo=UTC)
SVG = "{http://www.w3.org/2000/svg}"


def _upload(client: TestClient, objects: list[tuple[str, list[float]]], day: int) -> str:
    doc = manifest(objects=objects, start=START + timedelta(days=day), name=f"day {day}")
    r = client.post(f"{API}/sessions", json=doc, headers=ADMIN_HEADERS)
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job"]["id"])["status"] == "succeeded"
    return str(r.json()["session"]["id"])


def _marked(svg: str) -> dict[str, set[tuple[str, str]]]:
    """The picture's object groups by kind: (object id, label)."""
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG}svg"
    found: dict[str, set[tuple[str, str]]] = defaultdict(set)
    for group in root.iter(f"{SVG}g"):
        if "data-object" in group.attrib:
            found[group.attrib["class"]].add((group.attrib["data-object"],
                                              group.attrib["data-label"]))
    return found


def _changes(doc: dict[str, Any]) -> dict[str, set[tuple[str, str]]]:
    found: dict[str, set[tuple[str, str]]] = defaultdict(set)
    for change in doc["changes"]:
        found[change["type"]].add((change["object_id"], change["label"]))
    return found


def test_the_picture_marks_exactly_the_changes(client: TestClient) -> None:
    assert client.put(API, json={"name": "Home"}, headers=ADMIN_HEADERS).status_code == 201
    # the tv stands far to the side: the second patrol never looks at its place
    first = _upload(client, [("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.6, 0.8]),
                             ("couch", [3.5, -1.2, 0.4]), ("tv", [2.0, 6.0, 1.0])], 0)
    second = _upload(client, [("cup", [2.0, -0.8, 0.8]), ("couch", [3.5, -1.2, 0.4]),
                              ("bottle", [2.6, 0.9, 0.8])], 1)
    params = {"from": first, "to": second}
    doc = client.get(f"{API}/diff", params=params, headers=ADMIN_HEADERS).json()
    r = client.get(f"{API}/diff.svg", params=params, headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("image/svg+xml")
    marked = _marked(r.text)
    changes = _changes(doc)
    assert {k for k, v in changes.items() if v} >= {"missing", "new", "moved", "unobserved"}, doc
    for kind in ("missing", "new", "moved", "unobserved"):
        assert marked.get(kind, set()) == changes.get(kind, set()), kind
    # the moved objects are drawn at both places, every unchanged object in grey
    assert {i for i, _ in marked["moved-from"]} == {i for i, _ in changes["moved"]}
    assert ("couch" in {label for _, label in marked["unchanged"]})
    drawn = [i for kind, groups in marked.items() if kind != "moved-from" for i, _ in groups]
    assert len(drawn) == len(set(drawn)), marked  # each object once, as what it is
    assert len(marked["unchanged"]) == doc["counts"]["unchanged"], (marked, doc["counts"])
    assert "day 0 → day 1" in r.text

    since = client.get(f"{API}/changes.svg", params={"since": "2026-12-01T12:00:00Z"},
                       headers=ADMIN_HEADERS)
    assert since.status_code == 200, since.text
    assert _marked(since.text) == marked

    unknown = client.get(f"{API}/diff.svg", params={"from": first, "to": "nope"},
                         headers=ADMIN_HEADERS)
    assert unknown.status_code == 404
    assert unknown.headers["content-type"].startswith("application/problem+json")
    bad = client.get(f"{API}/changes.svg", params={"since": "soon"}, headers=ADMIN_HEADERS)
    assert bad.status_code == 422 and "query.since" in bad.text
