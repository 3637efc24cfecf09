"""The column-wise diff document equals the per-change construction it replaced.

``_reference_diff`` and ``_reference_change_doc`` are the code of ``app.domain.diff.diff``
and ``app.services.documents.change_doc`` before the diff went column-wise (one named
tuple per change, then one dict per tuple), kept here as the specification (verbatim but
for the boxes, rounded to 0.1 mm like the object list's since the documents grew). The
new path must give the same document, byte for byte once serialised, on simulated
histories (forward, backward, adjacent and far apart, with unobserved places) and on
arbitrary map states (moves at the threshold, replacements, numbers that are not a common
prefix, probabilities at rounding half-way points).
"""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime
from typing import Any, NamedTuple

import numpy as np
import orjson
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.db.models import SessionRecord
from app.domain.diff import diff
from app.domain.map_state import MapState, ObjectState
from app.domain.map_update import MapParams, apply_session, observed_places
from app.services.documents import changes_doc, changes_json, diff_doc, diff_wire_doc, round4

from ..domain.factories import map_state

A, OFF, U = ObjectState.ACTIVE, ObjectState.INACTIVE, ObjectState.UNKNOWN


# ------------------------------------------------------------------ the old construction


class _Box(NamedTuple):
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float


class _Change(NamedTuple):
    type: str
    number: int
    label: str
    before: _Box | None
    after: _Box | None
    probability: float
    distance: float | None = None
    replaces: int | None = None
    replaced_by: int | None = None


def _reference_diff(
    before: MapState, after: MapState, move_threshold: float = 0.3,
    replace_radius: float = 0.5, observed_in_to: NDArray[np.bool_] | None = None,
) -> tuple[list[_Change], dict[str, int]]:
    present_before = before.present
    idx_after = np.searchsorted(after.number, before.number)
    idx_after = np.clip(idx_after, 0, max(len(after) - 1, 0))
    in_after = (
        (after.number[idx_after] == before.number) if len(after) else np.zeros(len(before), bool)
    )
    state_after = np.full(len(before), ObjectState.UNKNOWN, dtype=np.int8)
    state_after[in_after] = after.state[idx_after[in_after]]
    displacement = np.full(len(before), np.inf)
    displacement[in_after] = np.linalg.norm(
        after.position[idx_after[in_after]] - before.position[in_after], axis=1
    )
    active = present_before & in_after & (state_after == ObjectState.ACTIVE)
    moved = active & (displacement > move_threshold)
    unchanged = active & ~moved
    # weakly sighted by the other map's session or before: there all along
    there = ~in_after & (before.first_seen > 0) & (before.first_seen <= after.sessions)
    missing = present_before & in_after & (state_after == ObjectState.INACTIVE)
    if observed_in_to is not None:
        missing |= present_before & ~in_after & np.asarray(observed_in_to, dtype=bool) & ~there
    unobserved = present_before & ~active & ~missing & ~there

    idx_before = np.searchsorted(before.number, after.number)
    idx_before = np.clip(idx_before, 0, max(len(before) - 1, 0))
    in_before = (
        before.number[idx_before] == after.number if len(before) else np.zeros(len(after), bool)
    )
    known_before = in_before & before.present[idx_before] if len(before) else in_before
    sighted = ~in_before & (after.first_seen > 0) & (after.first_seen <= before.sessions)
    new = (after.state == ObjectState.ACTIVE) & after.present & ~known_before & ~sighted

    rows_missing = np.flatnonzero(missing)
    rows_unobserved = np.flatnonzero(unobserved)
    rows_moved = np.flatnonzero(moved)
    rows_new = np.flatnonzero(new)
    p_missing = np.where(
        in_after[rows_missing],
        after.probability[idx_after[rows_missing]] if len(after) else 0.0,
        before.probability[rows_missing],
    )
    changes: list[_Change] = []
    changes += _changes("missing", before, rows_missing, _boxes(before, rows_missing), None,
                        p_missing)
    changes += _changes("unobserved", before, rows_unobserved, _boxes(before, rows_unobserved),
                        None, before.probability[rows_unobserved])
    changes += _changes("moved", before, rows_moved, _boxes(before, rows_moved),
                        _boxes(after, idx_after[rows_moved]),
                        after.probability[idx_after[rows_moved]], displacement[rows_moved])
    changes += _changes("new", after, rows_new, None, _boxes(after, rows_new),
                        after.probability[rows_new])
    changes = _link_replacements(changes, replace_radius)
    counts = {
        "new": int(new.sum()),
        "missing": int(missing.sum()),
        "moved": int(moved.sum()),
        "unobserved": int(unobserved.sum()),
        "unchanged": int(unchanged.sum()),
    }
    return changes, counts


def _boxes(state: MapState, rows: Any) -> list[_Box]:
    positions = state.position[rows].tolist()
    sizes = state.size[rows].tolist()
    yaws = state.yaw[rows].tolist()
    return [_Box(tuple(p), tuple(s), y) for p, s, y in zip(positions, sizes, yaws, strict=True)]


def _changes(kind: str, state: MapState, rows: Any, before: list[_Box] | None,
             after: list[_Box] | None, probability: Any, distance: Any = None) -> list[_Change]:
    numbers = state.number[rows].tolist()
    labels = state.label[rows].tolist()
    probabilities = np.asarray(probability, dtype=np.float64).tolist()
    distances = distance.tolist() if distance is not None else [None] * len(numbers)
    return [
        _Change(kind, numbers[k], labels[k], before[k] if before is not None else None,
                after[k] if after is not None else None, probabilities[k], distances[k])
        for k in range(len(numbers))
    ]


def _link_replacements(changes: list[_Change], radius: float) -> list[_Change]:
    gone = [c for c in changes if c.type == "missing"]
    came = [c for c in changes if c.type == "new"]
    if not gone or not came:
        return changes
    a = np.array([c.before.position for c in gone if c.before is not None])
    b = np.array([c.after.position for c in came if c.after is not None])
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    same = np.array([g.label for g in gone])[:, None] == np.array([n.label for n in came])[None]
    dist[same | (dist > radius)] = np.inf
    links: dict[int, int] = {}
    taken: set[int] = set()
    for flat in np.argsort(dist, axis=None):
        gi, ni = np.unravel_index(flat, dist.shape)
        if not np.isfinite(dist[gi, ni]):
            break
        if int(gi) in links or int(ni) in taken:
            continue
        links[int(gi)] = int(ni)
        taken.add(int(ni))
    if not links:
        return changes
    replaced_by = {gone[g].number: came[n].number for g, n in links.items()}
    replaces = {v: k for k, v in replaced_by.items()}
    out = []
    for c in changes:
        if c.type == "missing" and c.number in replaced_by:
            c = c._replace(replaced_by=replaced_by[c.number])
        elif c.type == "new" and c.number in replaces:
            c = c._replace(replaces=replaces[c.number])
        out.append(c)
    return out


def _box_doc(box: _Box | None) -> dict[str, Any] | None:
    """Boxes to 0.1 mm and 1e-4 rad (rounded since the documents grew evidence links)."""
    if box is None:
        return None
    return {"position": [round(float(v), 4) for v in box.position],
            "size": [round(float(v), 4) for v in box.size], "yaw": round(float(box.yaw), 4)}


def _reference_evidence(change: _Change, site: str, from_id: str,
                        to_id: str) -> dict[str, str | None]:
    """The snapshot links added with the evidence (app.services.evidence): of the ``from``
    session when the change has a ``before`` box, of the ``to`` session with an ``after``."""
    path = f"/api/v1/sites/{site}/objects/{int(change.number)}/snapshot?session="
    return {"before": path + from_id if change.before is not None else None,
            "after": path + to_id if change.after is not None else None}


def _reference_change_doc(change: _Change, site: str = "home", from_id: str = "id-from",
                          to_id: str = "id-to") -> dict[str, Any]:
    doc: dict[str, Any] = {
        "type": change.type,
        "object_id": str(int(change.number)),
        "label": change.label,
        "before": _box_doc(change.before),
        "after": _box_doc(change.after),
        "probability": round(change.probability, 4),
    }
    if change.distance is not None:
        doc["distance"] = round(change.distance, 4)
    doc["evidence"] = _reference_evidence(change, site, from_id, to_id)
    if change.replaces is not None:
        doc["replaces"] = str(int(change.replaces))
    if change.replaced_by is not None:
        doc["replaced_by"] = str(int(change.replaced_by))
    return doc


# ------------------------------------------------------------------ the comparison


def _record(name: str, day: int) -> SessionRecord:
    return SessionRecord(id=f"id-{name}", name=name,
                         started_at=datetime(2026, 1, 1 + day, 8, tzinfo=UTC))


FROM, TO = _record("from", 0), _record("to", 1)


def _plain(value: Any) -> Any:
    """Named tuples as plain tuples, dicts as their items in order, NaN as a string
    (NaN != NaN), for comparing exactly."""
    if isinstance(value, dict):
        return tuple((k, _plain(v)) for k, v in value.items())
    if isinstance(value, tuple | list):
        return tuple(_plain(v) for v in value)
    if isinstance(value, float) and value != value:
        return "nan"
    return value


def assert_same_document(before: MapState, after: MapState, move_threshold: float = 0.3,
                         observed_in_to: NDArray[np.bool_] | None = None) -> list[str]:
    """The new diff (named tuples and document) equals the reference; the change types."""
    ref_changes, ref_counts = _reference_diff(before, after, move_threshold,
                                              observed_in_to=observed_in_to)
    d = diff(before, after, move_threshold, observed_in_to=observed_in_to)
    assert d.counts == ref_counts
    # the named tuples, for callers that still read them
    assert _plain(d.changes) == _plain(ref_changes)
    expected = {
        "site": "home",
        "from": {"id": FROM.id, "name": FROM.name, "started_at": "2026-01-01T08:00:00Z"},
        "to": {"id": TO.id, "name": TO.name, "started_at": "2026-01-02T08:00:00Z"},
        "changes": [_reference_change_doc(c) for c in ref_changes],
        "counts": ref_counts,
    }
    got = diff_doc("home", FROM, TO, d)
    assert _plain(got) == _plain(expected)
    # same keys in the same order, same floats: the same bytes on the wire
    assert orjson.dumps(got) == orjson.dumps(expected)
    assert _plain(changes_doc(d.rows, "home", FROM.id, TO.id)) == _plain(expected["changes"])
    # the response's form: the changes written straight to JSON
    assert changes_json(d.rows, "home", FROM.id, TO.id) == orjson.dumps(expected["changes"])
    assert orjson.dumps(diff_wire_doc("home", FROM, TO, d)) == orjson.dumps(expected)
    return [c.type for c in ref_changes]


# -------------------------------------------------------------- simulated histories


@pytest.fixture(scope="module")
def history() -> tuple[list[MapState], list[Any]]:
    """The maps after every session of the demo scenario (a 4-room home over 3 days, one
    patrol of a single room), as the worker computes them, and each session's
    observations."""
    from app.manifest import SessionManifest
    from app.session_arrays import from_manifest
    from app.simulator.scenario import demo_scenario

    states: list[MapState] = []
    observations = []
    state = MapState.empty()
    for manifest in demo_scenario().manifests:
        obs = from_manifest(SessionManifest.model_validate(manifest)).observations()
        state = apply_session(state, obs, MapParams()).state
        states.append(state)
        observations.append(obs)
    return states, observations


def test_every_pair_of_a_simulated_history(history: tuple[list[MapState], list[Any]]) -> None:
    states, observations = history
    seen: dict[str, int] = {}
    backward_with_places = 0
    for i, before in enumerate(states):
        for j, after in enumerate(states):
            observed = None
            if j < i:  # back in time, as app.services.diffs asks for it
                observed = observed_places(before, observations[j], MapParams())
                backward_with_places += int(observed.any())
            for kind in assert_same_document(before, after, observed_in_to=observed):
                seen[kind] = seen.get(kind, 0) + 1
            # a threshold that makes the map's small corrections count as moves
            for kind in assert_same_document(before, after, 0.005, observed_in_to=observed):
                seen[kind] = seen.get(kind, 0) + 1
    # the history exercised every change type, and backward diffs that know the places
    assert set(seen) == {"new", "missing", "moved", "unobserved"}, seen
    assert backward_with_places > 0


# ------------------------------------------------------------ arbitrary map states

LABELS = ["cup", "chair", "book", 'a "quoted" \\ label', "tasse à café", "%s%d"]


@st.composite
def pairs(draw: st.DrawFn) -> tuple[MapState, MapState, NDArray[np.bool_] | None]:
    """Two map states of one site: objects numbered in order, each map a subset of them
    (usually a prefix, as the worker leaves them; sometimes not), moved by up to a metre,
    with replacements nearby and probabilities that are hard to round."""
    n = draw(st.integers(0, 14))
    numbers = np.cumsum(draw(st.lists(st.integers(1, 3), min_size=n, max_size=n)),
                        dtype=np.int64)
    labels = draw(st.lists(st.sampled_from(LABELS), min_size=n, max_size=n))
    base = [(draw(st.floats(-3.0, 3.0)), draw(st.floats(-3.0, 3.0)), 0.5) for _ in range(n)]
    # the session that first sighted each object (0: not known), and each map's session
    first_seen = draw(st.lists(st.integers(0, 4), min_size=n, max_size=n))
    tricky = st.sampled_from([0.00005, 0.12345, 0.99995, 0.5, 1.0, 0.0, 2.675e-5, 1 / 3])
    probability = st.one_of(st.floats(0.0, 1.0), tricky)

    # sizes and yaws: any double, for the JSON writing (NaN and infinities are null)
    anything = st.floats(allow_nan=True, allow_infinity=True)

    def one(keep: list[bool]) -> MapState:
        rows = [k for k in range(n) if keep[k]]
        k = len(rows)
        state = draw(st.lists(st.sampled_from([A, OFF, U]), min_size=k, max_size=k))
        kept = draw(st.lists(st.booleans(), min_size=k, max_size=k))
        step = draw(st.lists(st.sampled_from([0.0, 0.1, 0.3, 0.30001, 0.6]), min_size=k,
                             max_size=k))
        out = map_state(
            labels=[labels[r] for r in rows],
            positions=[(base[r][0] + s, base[r][1], base[r][2]) for r, s in
                       zip(rows, step, strict=True)],
            sizes=[(draw(anything), draw(anything), draw(anything)) for _ in rows],
            probability=draw(st.lists(probability, min_size=k, max_size=k)),
            state=state,
            present=[s == A or (s == U and p) for s, p in zip(state, kept, strict=True)],
            numbers=[int(numbers[r]) for r in rows],
        )
        return replace(out, yaw=np.asarray(draw(st.lists(anything, min_size=k, max_size=k)),
                                           dtype=np.float64).reshape(k),
                       first_seen=np.asarray([first_seen[r] for r in rows], np.int64),
                       sessions=draw(st.integers(0, 4)))

    def prefix() -> list[bool]:
        m = draw(st.integers(0, n))
        return [k < m for k in range(n)]

    subset = st.lists(st.booleans(), min_size=n, max_size=n)
    before = one(prefix() if draw(st.booleans()) else draw(subset))
    after = one(prefix() if draw(st.booleans()) else draw(subset))
    observed = None
    if draw(st.booleans()):
        observed = np.asarray(draw(st.lists(st.booleans(), min_size=len(before),
                                            max_size=len(before))), dtype=bool)
    return before, after, observed


@settings(max_examples=300, deadline=None)
@given(pairs(), st.sampled_from([0.3, 0.0, 1e9]))
def test_arbitrary_pairs_of_map_states(
    pair: tuple[MapState, MapState, NDArray[np.bool_] | None], threshold: float,
) -> None:
    before, after, observed = pair
    assert_same_document(before, after, threshold, observed_in_to=observed)
    assert_same_document(after, before, threshold)


def test_a_replacement_and_a_move_in_one_document() -> None:
    before = map_state(labels=["laptop", "cup", "book"],
                       positions=[(2.0, 1.0, 0.75), (0.0, 0.0, 0.8), (5.0, 5.0, 0.5)],
                       probability=[0.12345, 0.99995, 0.00005])
    after = map_state(
        labels=["laptop", "cup", "book", "book"],
        positions=[(2.0, 1.0, 0.75), (1.0, 0.0, 0.8), (5.0, 5.0, 0.5), (2.1, 1.0, 0.75)],
        state=[OFF, A, U, A], present=[False, True, True, True],
    )
    kinds = assert_same_document(before, after)
    assert kinds == ["missing", "unobserved", "moved", "new"]
    doc = diff_doc("home", FROM, TO, diff(before, after))
    assert doc["changes"][0]["replaced_by"] == "4"
    assert doc["changes"][3]["replaces"] == "1"
    assert doc["changes"][2]["distance"] == 1.0
    # backwards: the book that `to` observed is missing, the others unobserved
    kinds = assert_same_document(after, before, observed_in_to=np.array([0, 0, 0, 1], bool))
    assert kinds.count("missing") == 1


@settings(max_examples=500, deadline=None)
@given(st.lists(st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2.0, 2.0),
    st.integers(-100_000, 100_000).map(lambda k: (k + 0.5) / 1e4),  # half-way points
    st.integers(-100_000, 100_000).map(lambda k: k / 1e4),
), max_size=30))
@example([0.00005, 0.00015, 2.675, 1.00005, -0.00005, 0.0, -0.0, 5e-324, 1e300])
def test_round4_is_round(values: list[float]) -> None:
    got = round4(np.asarray(values, dtype=np.float64))
    expected = [round(v, 4) for v in values]
    assert len(got) == len(expected)
    for g, e in zip(got, expected, strict=True):
        assert (g == e and np.copysign(1.0, g) == np.copysign(1.0, e)) or (g != g and e != e)
