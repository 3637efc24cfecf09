"""Seed 003's probability equations (1), (3)-(5) against its Table II, and their bounds."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.domain.probability import (
    departure_cap,
    initial_probability,
    not_seen,
    seen_again,
    similarity,
)

# Table II: object, p after m = 0, the m = 1 term, p after m = 0 and m = 1 (None = "-").
TABLE_II: list[tuple[int, float | None, float | None, float]] = [
    (0, 0.4919, 0.00, 0.2460),
    (1, 0.4954, 0.00, 0.2477),
    (2, 0.4901, 0.5956, 0.5428),
    (3, 0.4961, 0.6477, 0.5719),
    (4, 0.4981, 0.8087, 0.6534),
    (5, 0.4861, 0.5414, 0.5138),
    (6, 0.4961, None, 0.4961),
    (7, 0.4896, 0.00, 0.2448),
    (8, 0.4279, 0.00, 0.2139),
    (9, 0.4733, 0.00, 0.2366),
    (10, 0.4785, None, 0.4785),
    (11, 0.4856, 0.00, 0.2428),
    (12, 0.4864, 0.00, 0.2432),
    (13, 0.4904, None, 0.4904),
    (14, None, 0.4975, 0.4975),
    (15, None, 0.4978, 0.4978),
    (16, None, 0.4787, 0.4787),
    (17, None, 0.4983, 0.4983),
    (18, None, 0.4030, 0.4030),
    (19, None, 0.4980, 0.4980),
]
# Table II rounds to four decimals; eq. (3) halves a sum of two rounded numbers.
TOLERANCE = 1.0e-4


def test_table_ii_from_equations_1_3_4_5() -> None:
    # m = 0: every object is new, p_0 = 0.5 · c (eq. 1), so c = 2 · p_0.
    old = [row for row in TABLE_II if row[1] is not None]
    p0_table = np.array([row[1] for row in old], dtype=np.float64)
    c0 = 2.0 * p0_table
    p0 = initial_probability(c0)
    np.testing.assert_allclose(p0, p0_table, atol=1e-12)

    # m = 1: seen again (eq. 3 with the similarity of eq. 4), missed (eq. 5) or unknown.
    expected_after = np.array([row[3] for row in old])
    after = p0.copy()
    for k, (_, _, measured, _) in enumerate(old):
        if measured is None:
            continue  # not expected: unknown, p unchanged
        if measured == 0.0:
            after[k] = not_seen(p0[k : k + 1], xi=0.0)[0]
            continue
        # the m = 1 column is the new measurement s · c; pick a plausible displacement
        moved_by = 0.05
        s = similarity(np.array([[moved_by, 0.0, 0.0]]), np.zeros((1, 3)))
        assert np.isclose(s[0], 1.0 / (1.0 + moved_by))
        c = np.array([measured]) / s
        after[k] = seen_again(p0[k : k + 1], c, s, xi=0.0)[0]
    np.testing.assert_allclose(after, expected_after, atol=TOLERANCE)

    # objects 6, 10 and 13 were not expected: they keep p
    for k, (number, _, measured, _) in enumerate(old):
        if measured is None:
            assert number in (6, 10, 13)
            assert after[k] == p0[k]

    # objects 14-19 are new in m = 1: p = 0.5 · c of the new session (eq. 1)
    new = [row for row in TABLE_II if row[1] is None]
    assert [row[0] for row in new] == [14, 15, 16, 17, 18, 19]
    first = np.array([row[2] for row in new], dtype=np.float64)
    np.testing.assert_allclose(initial_probability(2.0 * first), np.array([row[3] for row in new]))


def test_similarity_is_one_for_the_same_place_and_falls_with_distance() -> None:
    here = np.zeros((3, 3))
    there = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 3.0, 4.0]])
    np.testing.assert_allclose(similarity(here, there), [1.0, 0.5, 1.0 / 6.0])


def test_xi_keeps_a_floor_for_missed_objects() -> None:
    p = np.array([0.8])
    for _ in range(30):
        p = not_seen(p, xi=0.05)
    assert np.isclose(p[0], 0.05, atol=1e-6)


unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


@given(p=unit, c=unit, s=unit, xi=st.floats(min_value=0.0, max_value=0.5), k=st.integers(0, 50))
def test_probabilities_stay_in_the_unit_interval(
    p: float, c: float, s: float, xi: float, k: int
) -> None:
    values = np.concatenate(
        [
            initial_probability(np.array([c])),
            seen_again(np.array([p]), np.array([c]), np.array([s]), xi),
            not_seen(np.array([p]), xi),
            np.minimum(seen_again(np.array([p]), np.array([c]), np.array([s]), xi),
                       departure_cap(np.array([k]))),
        ]
    )
    assert np.all(values >= 0.0)
    assert np.all(values <= 1.0)


@given(k=st.integers(0, 1000))
def test_departure_cap_keeps_any_object_that_left_out_of_the_static_map(k: int) -> None:
    cap = float(departure_cap(np.array([k]))[0])
    assert 0.0 < cap <= 1.0
    assert (cap > 0.5) == (k == 0)
