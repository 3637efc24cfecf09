"""Seed 003 eq. 6: M_a = 1 − (Σ_{i∈a} p(o_i)) / n_a."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.domain.movability import movability


def test_movability_is_one_minus_the_mean_probability_of_the_class() -> None:
    labels = np.array(["cup", "sofa", "cup", "cup", "sofa"])
    p = np.array([0.2, 0.9, 0.4, 0.0, 0.7])
    out = {m.label: m for m in movability(labels, p)}
    assert list(out) == ["cup", "sofa"]  # sorted by label
    assert np.isclose(out["cup"].movability, 1.0 - (0.2 + 0.4 + 0.0) / 3)
    assert out["cup"].objects == 3
    assert np.isclose(out["sofa"].movability, 1.0 - (0.9 + 0.7) / 2)
    assert out["sofa"].objects == 2


def test_no_objects_no_classes() -> None:
    assert movability(np.zeros(0, dtype=str), np.zeros(0)) == []


@given(st.lists(st.tuples(st.sampled_from(["a", "b", "c"]), st.floats(0.0, 1.0)), min_size=1))
def test_movability_stays_in_the_unit_interval(rows: list[tuple[str, float]]) -> None:
    labels = np.array([r[0] for r in rows])
    p = np.array([r[1] for r in rows])
    for m in movability(labels, p):
        assert -1e-12 <= m.movability <= 1.0 + 1e-12
