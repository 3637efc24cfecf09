"""The map is a function of the session log (DESIGN.md principle 1).

Whatever the order in which sessions arrive, and whenever the worker runs in between (so
that a late session makes it recompute what follows), the site ends with the same objects,
states, probabilities and movability, and the same diff between every two sessions, as
when the sessions arrive in time order. Service layer on SQLite, no HTTP: fast enough for
a property test.
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.db import jobs, results, sessions, sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.services import ingest, maps
from app.services.diffs import diff_between
from app.services.documents import objects_doc
from app.settings import Settings
from app.simulator.scale import synthetic_sessions
from app.worker import Worker
from tests.conftest import make_settings
from tests.factories import manifest

SITE = "home"
MONDAY = datetime(2026, 12, 7, 8, 0, tzinfo=UTC)
CUP, LAPTOP, BOOK, BOTTLE = [2.0, 0.0, 0.8], [2.5, 0.6, 0.8], [3.0, -0.6, 0.8], [2.2, -0.3, 0.8]
LAPTOP_MOVED = [2.6, -1.2, 0.8]


def rooms() -> list[dict[str, Any]]:
    """Five patrols in time order: objects appear, move, disappear, come back; one patrol
    looks elsewhere, so that the others are unknown in it."""
    return [
        manifest(name="mon morning", start=MONDAY,
                 objects=[("cup", CUP), ("laptop", LAPTOP), ("book", BOOK)]),
        manifest(name="mon evening", start=MONDAY + timedelta(hours=11),
                 objects=[("cup", CUP), ("laptop", LAPTOP), ("book", BOOK),
                          ("bottle", BOTTLE)]),
        manifest(name="tue morning", start=MONDAY + timedelta(days=1),
                 objects=[("cup", CUP), ("laptop", LAPTOP_MOVED), ("bottle", BOTTLE)]),
        manifest(name="tue evening", start=MONDAY + timedelta(days=1, hours=11),
                 camera_at=[10.0, 10.0, 1.1], objects=[("chair", [12.0, 10.0, 0.5])]),
        manifest(name="wed morning", start=MONDAY + timedelta(days=2),
                 objects=[("cup", CUP), ("laptop", LAPTOP_MOVED), ("book", BOOK)]),
    ]


def late_move() -> list[dict[str, Any]]:
    """A move found a session late (``map_update`` step 7): of two books, one is taken to
    another room, which the next patrol sees first; the one after finds its old place
    empty (the two rows are merged), then the other room is seen again, then the first."""
    other, away = [2.3, 0.6, 0.8], [22.2, 20.2, 0.8]
    chair = ("chair", [22.0, 20.0, 0.5])
    elsewhere = {"camera_at": [20.0, 20.0, 1.1]}
    return [
        manifest(name="day 1", start=MONDAY,
                 objects=[("cup", CUP), ("book", BOOK), ("book", other)]),
        manifest(name="day 2", start=MONDAY + timedelta(days=1),
                 objects=[chair, ("book", away)], **elsewhere),
        manifest(name="day 3", start=MONDAY + timedelta(days=2),
                 objects=[("cup", CUP), ("book", other)]),
        manifest(name="day 4", start=MONDAY + timedelta(days=3),
                 objects=[chair, ("book", away)], **elsewhere),
        manifest(name="day 5", start=MONDAY + timedelta(days=4),
                 objects=[("cup", CUP), ("book", other), ("bottle", BOTTLE)]),
    ]


def synthetic() -> list[dict[str, Any]]:
    """Five noisy patrols of a small simulated world with moves, removals and additions."""
    return synthetic_sessions(5, 60, 80, np.random.default_rng(7), changes_per_session=4)


SCENARIOS: dict[str, Callable[[], list[dict[str, Any]]]] = {
    "rooms": rooms, "synthetic": synthetic, "late move": late_move}
COUNTERS = ("departures", "absences", "since_seen", "age", "merged_into")
"""Columns of the map that no document shows but the next session's update reads."""


class ServiceSite:
    """A fresh SQLite database with one site, fed through ingest.stage and ingest.store."""

    def __init__(self, root: Path) -> None:
        url = f"sqlite:///{root / 'objmap.db'}"
        upgrade(url)
        self.settings: Settings = make_settings(root, url)
        self.settings.upload_dir.mkdir(parents=True, exist_ok=True)
        self.database = Database.connect(url)
        self.worker = Worker(self.database, self.settings)
        with self.database.writing() as db:
            self.site = sites.create(db, SITE, "Home", 0.3)

    def upload(self, doc: dict[str, Any]) -> str:
        raw = orjson.dumps(doc)
        path = self.settings.upload_dir / "upload.json"
        path.write_bytes(raw)
        staged = ingest.stage(path, "application/json", self.settings)
        _, job, created = ingest.store(self.database, self.site, staged,
                                       sha256=hashlib.sha256(raw).hexdigest(),
                                       idempotency_key=None, settings=self.settings)
        assert created
        return job.id

    def work(self) -> None:
        for _ in range(100):
            if not self.worker.run_once():
                return
        pytest.fail("the worker never ran out of work")

    def outcome(self) -> dict[str, Any]:
        """Everything derived: objects (with their histories), movability, the map after each
        session, every diff (sessions by name, since ids differ between databases)."""
        with self.database.reading() as db:
            order = sessions.in_time_order(db, SITE)
            assert [s.status for s in order] == ["processed"] * len(order)
            assert results.seqs(db, SITE) == {s.id: i for i, s in enumerate(order)}
            latest = results.latest_session_id(db, SITE)
            names = {s.id: f"<{s.name}>" for s in order}
            out: dict[str, Any] = {
                "sessions": [s.name for s in order],
                "objects": maps.objects(db, SITE),
                "movability": [(m.label, m.movability, m.objects)
                               for m in results.latest_movability(db, latest or "")],
                "movability_history": _by_name(maps.movability_history(db, SITE), names),
            }
            for o in out["objects"]:
                out[f"object {o['id']}"] = _by_name(maps.object_detail(db, SITE, o["id"]), names)
            for a in order:
                state = results.snapshot(db, a.id)
                out[f"map after {a.name}"] = None if state is None else objects_doc(state)
                out[f"counters after {a.name}"] = None if state is None else {
                    column: getattr(state, column).tolist() for column in COUNTERS}
                for b in order:
                    out[f"diff {a.name} -> {b.name}"] = _by_name(
                        diff_between(db, self.site, a, b), names)
        return out

    def close(self) -> None:
        self.database.dispose()


def _by_name(doc: Any, names: dict[str, str]) -> Any:
    """The document with every session id replaced by the session's name, also inside
    links (the evidence of a change names its session: ``…/snapshot?session=<id>``)."""
    if isinstance(doc, dict):
        return {k: _by_name(v, names) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_by_name(v, names) for v in doc]
    if isinstance(doc, str):
        if doc in names:
            return names[doc]
        head, found, tail = doc.rpartition("?session=")
        return f"{head}?session={names.get(tail, tail)}" if found else doc
    return doc


def _run(root: Path, docs: list[dict[str, Any]], order: list[int],
         work_after: list[bool]) -> dict[str, Any]:
    site = ServiceSite(root)
    try:
        for i, w in zip(order, work_after, strict=True):
            site.upload(docs[i])
            if w:
                site.work()
        site.work()
        return site.outcome()
    finally:
        site.close()


@pytest.fixture(scope="module")
def in_time_order(tmp_path_factory: pytest.TempPathFactory) -> Iterator[
    Callable[[str], dict[str, Any]]
]:
    """The outcome of uploading a scenario in time order, the worker running after each."""
    cache: dict[str, dict[str, Any]] = {}

    def get(name: str) -> dict[str, Any]:
        if name not in cache:
            docs = SCENARIOS[name]()
            n = len(docs)
            cache[name] = _run(tmp_path_factory.mktemp(name), docs, list(range(n)), [True] * n)
        return cache[name]

    yield get


def test_the_scenarios_exercise_the_map(in_time_order: Callable[[str], dict[str, Any]]) -> None:
    """Sanity: the reference maps have objects in every state, moves and missing objects."""
    for name in SCENARIOS:
        ref = in_time_order(name)
        counts = {k: sum(d["counts"][k] for key, d in ref.items() if key.startswith("diff "))
                  for k in ("new", "missing", "moved", "unobserved")}
        assert all(counts.values()), (name, counts)
    merged = in_time_order("late move")["counters after day 3"]["merged_into"]
    assert sum(1 for m in merged if m) == 1, merged  # the late move is found
    rooms_map = in_time_order("rooms")
    assert {o["label"] for o in rooms_map["objects"]} == {"cup", "laptop", "book", "bottle",
                                                         "chair"}
    assert {o["state"] for o in rooms_map["objects"]} == {"active", "inactive", "unknown"}


@settings(max_examples=10, deadline=None)
@given(
    scenario=st.sampled_from(sorted(SCENARIOS)),
    order=st.permutations(range(5)),
    work_after=st.lists(st.booleans(), min_size=5, max_size=5),
)
def test_any_upload_order_gives_the_map_of_the_time_order(
    in_time_order: Callable[[str], dict[str, Any]], scenario: str, order: list[int],
    work_after: list[bool],
) -> None:
    expected = in_time_order(scenario)
    with tempfile.TemporaryDirectory() as root:
        got = _run(Path(root), SCENARIOS[scenario](), list(order), work_after)
    assert got == expected


@pytest.mark.parametrize(("order", "work_after"), [
    ([4, 3, 2, 1, 0], [True] * 5),  # backwards: each upload replays all that follows
    ([2, 0, 4, 1, 3], [True, False, True, True, False]),  # the merge undone and redone
])
def test_a_move_found_late_is_the_same_in_any_order(
    in_time_order: Callable[[str], dict[str, Any]], order: list[int], work_after: list[bool],
) -> None:
    with tempfile.TemporaryDirectory() as root:
        got = _run(Path(root), late_move(), order, work_after)
    assert got == in_time_order("late move")


def test_a_late_session_is_applied_in_its_time_order(
    tmp_path: Path, in_time_order: Callable[[str], dict[str, Any]],
) -> None:
    docs = rooms()
    site = ServiceSite(tmp_path)
    try:
        for doc in docs[1:]:
            site.upload(doc)
            site.work()
        before = site.outcome()
        assert "mon morning" not in before["sessions"]

        # Monday morning's patrol arrives last, after everything that followed it
        job_id = site.upload(docs[0])
        with site.database.reading() as db:
            assert sessions.in_time_order(db, SITE)[0].name == "mon morning"
        site.work()
        with site.database.reading() as db:
            job = jobs.get(db, job_id)
            assert job is not None and job.status == "succeeded"
            # it went first, and everything after it was recomputed
            assert job.result == {"replayed_sessions": len(docs), "from_seq": 0}
            order = sessions.in_time_order(db, SITE)
            seqs = results.seqs(db, SITE)
            assert [(s.name, seqs[s.id]) for s in order] == [
                (d["name"], i) for i, d in enumerate(docs)]
        after = site.outcome()
    finally:
        site.close()
    assert after == in_time_order("rooms")
    assert after != before
    first = after["diff mon morning -> mon evening"]
    assert [(c["type"], c["label"]) for c in first["changes"] if c["type"] != "unchanged"] == [
        ("new", "bottle")]
