"""MapState's row helpers cover every column, so a column the map grows is carried along."""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from app.domain.map_state import _COLUMNS, MAX_OBSERVERS, MapState


def test_the_column_table_lists_every_row_aligned_field() -> None:
    site_wide = ("next_number", "sessions", "weak", "patrols")
    assert list(_COLUMNS) == [f.name for f in fields(MapState) if f.name not in site_wide]


def test_rows_select_and_concat_carry_every_column() -> None:
    a = MapState.rows(2, 3, number=np.array([1, 2]), label=np.array(["cup", "tv"]),
                      absences=np.array([0, 4]))
    assert a.observers.shape == (2, MAX_OBSERVERS, 3) and np.isnan(a.observers).all()
    assert a.departures.tolist() == [0, 0] and a.state.dtype == np.int8
    b = MapState.rows(1, 5, number=np.array([3]), label=np.array(["chair"]))
    both = a.concat(b)
    assert both.number.tolist() == [1, 2, 3] and both.next_number == 5
    assert both.label.tolist() == ["cup", "tv", "chair"]
    picked = both.select(np.array([False, True, True]))
    for name in _COLUMNS:
        assert len(getattr(picked, name)) == 2, name
    assert picked.absences.tolist() == [4, 0] and picked.label.tolist() == ["tv", "chair"]
    assert len(MapState.empty()) == 0
