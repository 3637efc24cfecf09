"""The contract's diff between two stored map states."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.domain.diff import diff
from app.domain.map_state import MapState, ObjectState

from .factories import map_state

A, OFF, U = ObjectState.ACTIVE, ObjectState.INACTIVE, ObjectState.UNKNOWN


@st.composite
def states(draw: st.DrawFn) -> MapState:
    """Map states as apply_session leaves them: active objects are present, inactive ones
    are not, unknown ones keep whatever they were."""
    n = draw(st.integers(0, 12))
    xy = st.floats(-20.0, 20.0, allow_nan=False)
    state = draw(st.lists(st.sampled_from([A, OFF, U]), min_size=n, max_size=n))
    kept = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    return map_state(
        labels=draw(st.lists(st.sampled_from(["cup", "chair", "book"]), min_size=n, max_size=n)),
        positions=[(draw(xy), draw(xy), 0.5) for _ in range(n)],
        probability=draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)),
        state=state,
        present=[s == A or (s == U and k) for s, k in zip(state, kept, strict=True)],
    )


@settings(max_examples=60, deadline=None)
@given(states())
def test_a_map_against_itself_has_no_new_missing_or_moved(state: MapState) -> None:
    out = diff(state, state)
    assert out.counts["new"] == 0
    assert out.counts["moved"] == 0
    assert out.counts["missing"] == 0
    assert not [c for c in out.changes if c.type in ("new", "missing", "moved")]


def _before_after() -> tuple[MapState, MapState]:
    before = map_state(
        labels=["sofa", "cup", "laptop", "book"],
        positions=[(1.0, 1.0, 0.4), (2.0, 1.0, 0.8), (4.0, 4.0, 0.75), (6.0, 1.0, 0.5)],
    )
    after = map_state(
        labels=["sofa", "cup", "laptop", "book", "backpack"],
        positions=[(1.0, 1.0, 0.4), (3.5, 1.0, 0.8), (4.0, 4.0, 0.75), (6.0, 1.0, 0.5),
                   (7.0, 2.0, 0.2)],
        state=[A, A, OFF, U, A],
        present=[True, True, False, True, True],
    )
    return before, after


def test_the_change_types() -> None:
    before, after = _before_after()
    out = diff(before, after)
    kinds = {c.number: c.type for c in out.changes}
    assert kinds == {2: "moved", 3: "missing", 4: "unobserved", 5: "new"}
    assert out.counts == {"new": 1, "missing": 1, "moved": 1, "unobserved": 1, "unchanged": 1}
    moved = next(c for c in out.changes if c.type == "moved")
    assert moved.before is not None and moved.after is not None
    assert np.isclose(moved.distance or 0.0, 1.5)


def test_new_one_way_is_missing_the_other_way() -> None:
    before, after = _before_after()
    forward = diff(before, after)
    new = {(c.number, c.label) for c in forward.changes if c.type == "new"}
    assert new == {(5, "backpack")}
    # both sessions observed the backpack's place: what is new one way is missing the other
    backward = diff(after, before, observed_in_to=np.ones(len(after), bool))
    missing = {(c.number, c.label) for c in backward.changes if c.type == "missing"}
    assert new <= missing
    # without knowing whether the earlier session looked there, the answer is "unobserved"
    unsure = diff(after, before)
    assert (5, "unobserved") in {(c.number, c.type) for c in unsure.changes}
    assert 5 not in {c.number for c in unsure.changes if c.type == "missing"}


def test_an_object_believed_gone_and_found_again_is_new_again() -> None:
    before = map_state(labels=["cup"], positions=[(1.0, 1.0, 0.8)], state=[OFF], present=[False])
    after = map_state(labels=["cup"], positions=[(1.0, 1.0, 0.8)], state=[A], present=[True])
    assert [c.type for c in diff(before, after).changes] == ["new"]


def test_a_replacement_links_missing_and_new() -> None:
    before = map_state(labels=["laptop"], positions=[(2.0, 1.0, 0.75)])
    after = map_state(
        labels=["laptop", "book"], positions=[(2.0, 1.0, 0.75), (2.1, 1.0, 0.75)],
        state=[OFF, A], present=[False, True],
    )
    out = {c.type: c for c in diff(before, after).changes}
    assert out["missing"].replaced_by == 2
    assert out["new"].replaces == 1
