"""Partial detections in the map update: lifted boxes that are not a measurement of the
whole object (cut by the image border, mostly hidden) confirm a mapped object, and never
place one: no new object, no move, and the object keeps its box."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from app.domain.diff import diff
from app.domain.map_state import MapState, ObjectState
from app.domain.map_update import MapParams, apply_session
from app.domain.observations import SessionObservations

from .factories import WorldObject, loop_poses, patrol

ROOM = [(0.8, 0.6), (7.2, 0.6), (7.2, 3.4), (0.8, 3.4)]
CHAIR = (0.45, 0.45, 0.9)
WORLD: list[WorldObject] = [
    ("couch", (2.0, 1.5, 0.42), (1.9, 0.9, 0.85)),
    ("chair", (5.0, 2.5, 0.45), CHAIR),
    ("dining table", (4.0, 1.5, 0.38), (1.2, 0.8, 0.76)),
    ("potted plant", (1.5, 3.0, 0.45), (0.4, 0.4, 0.9)),
]


def _with_partial(session: SessionObservations, label: str) -> SessionObservations:
    """The session with every detection of ``label`` marked partial."""
    det = session.detections
    return replace(session, detections=replace(det, partial=det.label == label))


def _first() -> MapState:
    return apply_session(MapState.empty(), patrol(WORLD, loop_poses(ROOM)), MapParams()).state


def test_a_chair_seen_only_in_part_is_confirmed_where_it_was() -> None:
    """The chair's lifted boxes are off by 0.35 m (what a view cut by the image border
    gives): taken as whole boxes the chair would be missing and a new one beside it; as
    partial ones the chair is seen again, active, at its mapped place, and the diff is
    empty."""
    before = _first()
    off = [("chair", (5.0, 2.85, 0.45), (0.45, 0.3, 0.9)) if o[0] == "chair" else o
           for o in WORLD]
    session = patrol(off, loop_poses(ROOM))
    whole = apply_session(before, session, MapParams()).state
    assert {c.label for c in diff(before, whole).changes} == {"chair"}  # missing + new
    after = apply_session(before, _with_partial(session, "chair"), MapParams()).state
    assert not diff(before, after).changes
    chair = int(np.flatnonzero(after.label == "chair")[0])
    assert after.state[chair] == ObjectState.ACTIVE and after.present[chair]
    np.testing.assert_allclose(after.position[chair], before.position[chair])
    np.testing.assert_allclose(after.size[chair], before.size[chair])
    assert after.probability[chair] > before.probability[chair]


def test_partial_detections_create_no_new_object_and_no_move() -> None:
    """A backpack seen only in part is not added to the map; a chair that left its place
    and is seen only in part elsewhere is missing, not moved (its new box is no place)."""
    before = _first()
    changed = [("chair", (6.5, 1.2, 0.45), CHAIR) if o[0] == "chair" else o for o in WORLD]
    changed.append(("backpack", (3.0, 3.0, 0.23), (0.32, 0.2, 0.45)))
    session = patrol(changed, loop_poses(ROOM))
    whole = apply_session(before, session, MapParams()).state
    assert {(c.type, c.label) for c in diff(before, whole).changes} == {
        ("moved", "chair"), ("new", "backpack")}
    det = session.detections
    partial = (det.label == "backpack") | (det.label == "chair")
    after = apply_session(
        before, replace(session, detections=replace(det, partial=partial)), MapParams()
    ).state
    assert len(after) == len(before)
    assert {(c.type, c.label) for c in diff(before, after).changes} == {("missing", "chair")}
