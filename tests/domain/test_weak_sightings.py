"""Sightings too weak to map (``weak_sightings``): pairing by place in lifted sessions."""

from __future__ import annotations

import numpy as np

from app.domain.visibility import MAX_OBSERVERS
from app.domain.weak_sightings import WeakSightings


def _sightings(centers: list[tuple[float, float, float]], first: list[int],
               size: tuple[float, float, float] = (0.9, 0.9, 0.85)) -> WeakSightings:
    n = len(centers)
    return WeakSightings(np.array(["couch"] * n), np.array(centers, np.float64),
                         np.tile(size, (n, 1)), np.full(n, 0.8),
                         np.full((n, MAX_OBSERVERS, 3), np.nan),
                         np.array(first, np.int64), np.array(first, np.int64))


COUCH = (np.array(["couch"]), np.array([[2.0, 1.5, 0.42]]), np.array([[1.9, 0.9, 0.85]]))


def test_with_a_margin_a_piece_inside_the_grown_box_pairs_whatever_its_size() -> None:
    """A piece of a couch 0.7 m from its centre along its length (a 0.9 m box against a
    1.9 m one) pairs with it by place; without the margin, by centre distance and size,
    it does not."""
    weak = _sightings([(2.7, 1.5, 0.42)], [1])
    label, center, size = COUCH
    assert weak.pairs(label, center, size, 0.25, 1.6, np.zeros(1), 0.3)[1].tolist() == [0]
    assert weak.pairs(label, center, size, 0.25, 1.6)[1].tolist() == []
    # outside the box grown by the margin, or of another label: no pair
    far = _sightings([(3.4, 1.5, 0.42)], [1])
    assert far.pairs(label, center, size, 0.25, 1.6, np.zeros(1), 0.3)[1].tolist() == []
    assert weak.pairs(np.array(["bed"]), center, size, 0.25, 1.6, np.zeros(1),
                      0.3)[1].tolist() == []


def test_with_a_margin_the_earliest_sighting_is_preferred_to_the_nearest() -> None:
    """Two pieces inside the couch's box: the one first seen in session 1, 0.6 m off, is
    chosen over the one of session 2 at the couch's centre (the couch dates from 1)."""
    weak = _sightings([(2.0, 1.5, 0.42), (2.6, 1.5, 0.42)], [2, 1])
    label, center, size = COUCH
    i, w = weak.pairs(label, center, size, 0.25, 1.6, np.zeros(1), 0.3)
    assert i.tolist() == [0] and weak.first[w].tolist() == [1]
    i, w = weak.pairs(label, center, size, 0.25, 2.5)
    assert weak.first[w].tolist() == [2]  # by distance alone, without the margin
