"""Appearance models of geometric objects (app.domain.appearance, seed 001 III-B)."""

from __future__ import annotations

import numpy as np
import pytest

from app.domain.appearance import (
    ABSENT,
    MAX_VIEWS,
    NOVEL_DISTANCE,
    AppearanceModels,
    Sighting,
    match_to_models,
)


def sighting(number: int, *views: np.ndarray) -> Sighting:
    return Sighting(number, "seen", np.zeros(3), np.zeros(3), 0.0, 0, tuple(views))


def test_models_grow_by_novel_views_and_keep_the_newest() -> None:
    models = AppearanceModels()
    for seq in range(MAX_VIEWS + 3):
        models = models.with_sightings([sighting(7, np.full(4, float(seq)))])
    assert len(models.views[7]) == MAX_VIEWS
    assert models.views[7][-1].tolist() == [MAX_VIEWS + 2.0] * 4
    assert models.views[7][0].tolist() == [3.0] * 4
    assert not models.novel(7, np.full(4, 5.0 + 0.5 * NOVEL_DISTANCE / 2))
    assert models.novel(7, np.full(4, 5.5))
    assert models.novel(8, np.zeros(4)) and not models.novel(7, None)


def test_a_view_matches_the_nearest_stored_view_of_any_side() -> None:
    front, side = np.zeros(4), np.full(4, 3.0)
    models = AppearanceModels().with_sightings([sighting(1, front, side),
                                                sighting(2, np.full(4, 10.0))])
    d = models.distances(np.array([side + 0.1, [np.nan] * 4]), np.array([1, 2, 3]))
    assert d[0, 0] == pytest.approx(0.2)
    assert d[0, 1] == pytest.approx(np.linalg.norm(np.full(4, 6.9)))
    assert np.isinf(d[0, 2]) and np.isinf(d[1]).all()


def test_matching_is_one_to_one_and_bounded() -> None:
    models = AppearanceModels().with_sightings(
        [sighting(1, np.zeros(4)), sighting(2, np.full(4, 1.0))])
    # both clusters look most like object 1; the assignment gives each its own
    pairs = match_to_models(models, np.array([np.full(4, 0.1), np.full(4, 0.3)]),
                            np.array([1, 2]), 2.0)
    assert sorted(pairs) == [(0, 0), (1, 1)]
    assert match_to_models(models, np.array([np.full(4, 9.0)]), np.array([1, 2]), 0.8) == []
    assert match_to_models(models, np.zeros((0, 4)), np.array([1]), 0.8) == []


def test_absent_counts_the_sessions_in_a_row_that_looked_and_did_not_see() -> None:
    def of(number: int, kind: str) -> Sighting:
        return Sighting(number, kind, np.zeros(3), np.zeros(3), 0.0)

    models = AppearanceModels()
    for kinds in ([(1, "latent"), (2, "latent")], [(1, ABSENT)], [(1, ABSENT), (2, ABSENT)],
                  [(2, "seen")], [(1, ABSENT)]):
        models = models.with_sightings([of(n, k) for n, k in kinds])
    # object 1: three absent in a row; object 2: shown again after one, so none
    assert models.absent == {1: 3}
