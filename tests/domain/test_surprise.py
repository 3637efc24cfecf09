"""The surprise score of a change: the documented formula, its order and its bounds."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.domain.surprise import MAX_SURPRISE, UNKNOWN_MOVABILITY, ranking, surprise

unit = st.floats(0.0, 1.0)
metres = st.floats(0.0, 1e4)


def one(kind: str, p: float, m: float, d: float | None = None) -> float:
    return float(surprise([kind], [p], [m], None if d is None else [d])[0])


def test_the_formula_of_the_docstring() -> None:
    p, m, d = 0.8, 0.25, 1.5
    assert math.isclose(one("missing", p, m), (1 - m) * (-math.log2(1 - p) + 1))
    assert math.isclose(one("moved", p, m, d),
                        (1 - m) * 0.5 * (1 - 1 / (1 + d)) * -math.log2(1 - p))
    assert math.isclose(one("new", 0.3, m), (1 - m) * 1.0)


def test_a_missing_television_outranks_a_moved_cup() -> None:
    tv = one("missing", 0.9, 0.05)
    cup_moved = one("moved", 0.35, 0.7, 2.0)
    cup_missing = one("missing", 0.35, 0.7)
    assert tv > cup_missing > cup_moved
    order = ranking(surprise(["moved", "unobserved", "missing"], [0.35, 0.95, 0.9],
                             [0.7, 0.0, 0.05], [2.0, np.nan, np.nan]))
    assert order.tolist() == [2, 0, 1]


def test_unobserved_has_no_score_and_ranks_last() -> None:
    s = surprise(["unobserved", "new", "unobserved", "moved"], [0.99, 0.4, 0.5, 0.01],
                 [0.0, 0.9, 0.0, 0.9], [0.0, 0.0, 0.0, 0.31])
    assert np.isnan(s[0]) and np.isnan(s[2])
    assert ranking(s).tolist() == [1, 3, 0, 2]


def test_unknown_class_counts_as_half_movable() -> None:
    assert one("missing", 0.6, math.nan) == one("missing", 0.6, UNKNOWN_MOVABILITY)
    assert one("new", 0.4, math.nan) == 0.5


def test_far_moves_and_certain_objects_stay_bounded() -> None:
    assert one("missing", 1.0, 0.0) == MAX_SURPRISE
    assert one("moved", 1.0, 0.0, math.inf) < MAX_SURPRISE
    assert math.isclose(one("moved", 0.5, 0.0, math.inf), 0.5)
    assert one("moved", 0.9, 0.0, 0.0) == 0.0
    assert one("missing", 0.0, 1.0) == 0.0


@given(unit, unit, metres)
def test_moved_is_less_surprising_than_missing_for_the_same_object(p: float, m: float,
                                                                  d: float) -> None:
    assert one("moved", p, m, d) <= one("missing", p, m)
    if m < 1.0:
        assert one("moved", p, m, d) < one("missing", p, m)


@given(st.sampled_from(["missing", "moved", "new"]), unit, unit, metres)
def test_bounds(kind: str, p: float, m: float, d: float) -> None:
    assert 0.0 <= one(kind, p, m, d) <= MAX_SURPRISE


@given(st.sampled_from(["missing", "moved"]), unit, unit, unit, st.floats(0.01, 1e3))
def test_monotone(kind: str, p1: float, p2: float, m: float, d: float) -> None:
    lo, hi = sorted((p1, p2))
    # more certain objects are more surprising when they go
    assert one(kind, lo, m, d) <= one(kind, hi, m, d) + 1e-12
    # more movable classes are less surprising
    m_lo, m_hi = sorted((p1, p2))
    assert one(kind, hi, m_hi, d) <= one(kind, hi, m_lo, d) + 1e-12
    # farther moves are more surprising
    if kind == "moved":
        assert one(kind, hi, m, d) <= one(kind, hi, m, 2 * d) + 1e-12


def test_vectorised_over_a_thousand_changes() -> None:
    rng = np.random.default_rng(3)
    kinds = rng.choice(["missing", "moved", "new", "unobserved"], 1000)
    s = surprise(kinds, rng.random(1000), rng.random(1000), rng.random(1000) * 5)
    assert s.shape == (1000,)
    assert np.isnan(s[kinds == "unobserved"]).all()
    assert np.isfinite(s[kinds != "unobserved"]).all()
    order = ranking(s)
    ranked = s[order]
    finite = ranked[~np.isnan(ranked)]
    assert (np.diff(finite) <= 0).all()
    assert np.isnan(ranked[len(finite):]).all()


def test_no_changes() -> None:
    assert surprise([], [], []).shape == (0,)
    assert ranking([]).tolist() == []
