"""Co-visibility is tested in chunks of pairs (bounded memory for long sessions): the
chunked test keeps exactly the pairs that one pass over all of them keeps."""

from __future__ import annotations

import numpy as np
import pytest

from app.domain import visibility
from app.domain.map_state import MAX_OBSERVERS
from app.domain.visibility import Sightings, VisibilityParams, keep_covisible

from .factories import frames, look_at

HEAD = np.array([0.0, 0.0, 1.1])


def test_chunked_covisibility_keeps_the_same_pairs(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-3.0, 3.0, (40, 3))
    # observers near the cameras' positions, some padded with NaN, some points unseen
    observers = np.full((len(points), MAX_OBSERVERS, 3), np.nan)
    for p in range(len(points)):
        k = int(rng.integers(0, MAX_OBSERVERS + 1))
        observers[p, :k] = rng.uniform(-1.0, 1.0, (k, 3)) + HEAD
    f = frames([look_at(tuple(rng.uniform(-1.0, 1.0, 3) + HEAD), (3.0, 0.0, 0.5))
                for _ in range(60)])
    pairs = Sightings(np.repeat(np.arange(60), len(points)), np.tile(np.arange(len(points)), 60))
    params = VisibilityParams(sight_radius=0.5)

    whole = keep_covisible(pairs, points, observers, f, params)
    monkeypatch.setattr(visibility, "_PAIR_CHUNK", 7)
    chunked = keep_covisible(pairs, points, observers, f, params)

    assert 0 < whole.frame.size < pairs.frame.size  # the test keeps some, drops some
    np.testing.assert_array_equal(chunked.frame, whole.frame)
    np.testing.assert_array_equal(chunked.point, whole.point)
