"""How surprising a change is, given what the map believed before it (DESIGN.md, "Beyond
the papers": a missing sofa matters more than a missing cup).

Inputs per change: p, the probability the map gave the object of being found again at its
place before the change (seed 003 eqs. 1, 3-5), M_a, the movability of its class before
the change (seed 003 eq. 6: M_a = 1 − mean p over the class), and for a move the distance
d it went. In bits:

* ``missing``:  S = (1 − M_a) · (−log2(1 − p) + 1)
* ``moved``:    S = (1 − M_a) · ½ · (1 − s(d)) · −log2(1 − p),   s(d) = 1 / (1 + d)
* ``new``:      S = (1 − M_a) · 1
* ``unobserved``: no score (NaN): the patrol did not look, there is nothing to be
  surprised by.

Why:

* −log2(1 − p) is the information content of "not at its place", the outcome the map
  gave probability 1 − p: an object the map was sure of (a television, p → 1) says much
  when it is gone, one that is rarely where it was (a cup) says little.
* The map has no evidence on whether an object away from its place was moved or taken
  away, so it splits 1 − p evenly between the two, as eq. 1 starts a new object at 0.5
  "as we do not know yet how dynamic the object is". Missing (not found anywhere the
  patrol looked) is the outcome ``gone``: −log2(½ (1 − p)) = −log2(1 − p) + 1.
* A moved object is still in the home: only its place was wrong, and by as much as
  eq. 4's similarity s(d) withholds from a re-sighting at distance d (a shift of 10 cm is
  almost no news, one across the house almost a full absence). It weighs half of a
  missing one (what an alarm asks about is loss), so for the same object, at any
  distance, moved < missing.
* A new object at a place the map had no belief about: eq. 1's even prior, 1 bit.
* (1 − M_a) is the mean probability of the class (eq. 6), how immovable the class has
  proved to be: changes of furniture weigh more than changes of cups. A class the map
  has not seen yet counts as ``UNKNOWN_MOVABILITY`` (0.5, eq. 1 again).

p is clipped to [0, ``P_MAX``], so S lies in [0, ``MAX_SURPRISE``] (11 bits). S grows
with p and with d, and falls as M_a grows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

P_MAX = 1.0 - 2.0**-10
"""Largest probability used: −log2(1 − p) stays within 10 bits."""
GONE_BITS = 1.0
"""−log2(½): "taken away" rather than "moved elsewhere", for lack of evidence either way."""
NEW_BITS = 1.0
"""−log2(½): seed 003 eq. 1's even prior for an object the map knows nothing about."""
MOVED_WEIGHT = 0.5
"""A moved object is still in the home: half the weight of a missing one."""
UNKNOWN_MOVABILITY = 0.5
"""Movability of a class the map has not seen yet."""
MAX_SURPRISE = -float(np.log2(1.0 - P_MAX)) + GONE_BITS

SCORED = ("missing", "moved", "new")


def not_there_bits(probability: ArrayLike) -> FloatArray:
    """−log2(1 − p): the information of "not at its place", p clipped to [0, P_MAX]."""
    p = np.clip(np.asarray(probability, dtype=np.float64), 0.0, P_MAX)
    return np.asarray(-np.log2(1.0 - p), dtype=np.float64)


def surprise(
    kind: Sequence[str] | NDArray[np.str_],
    probability: ArrayLike,
    movability: ArrayLike,
    distance: ArrayLike | None = None,
) -> FloatArray:
    """Surprise in bits of N changes (module docstring), NaN for ``unobserved``.

    Parameters
    ----------
    kind : (N,) change types of the diff document (``missing``, ``moved``, ``new``,
        ``unobserved``).
    probability : (N,) p before the change, in [0, 1] (ignored for ``new``).
    movability : (N,) M_a of the object's class before the change, in [0, 1]; NaN for a
        class the map has not seen (counts as ``UNKNOWN_MOVABILITY``).
    distance : (N,) metres a moved object went (ignored for other types); NaN or absent
        counts as 0.
    """
    kinds = np.asarray(kind, dtype=str)
    n = kinds.shape[0]
    p = np.broadcast_to(np.asarray(probability, dtype=np.float64), (n,))
    m = np.broadcast_to(np.asarray(movability, dtype=np.float64), (n,))
    m = np.clip(np.where(np.isnan(m), UNKNOWN_MOVABILITY, m), 0.0, 1.0)
    d = np.zeros(n) if distance is None else np.broadcast_to(
        np.asarray(distance, dtype=np.float64), (n,))
    d = np.maximum(np.nan_to_num(d, nan=0.0, posinf=np.inf), 0.0)
    bits = not_there_bits(p)
    away = 1.0 - 1.0 / (1.0 + d)  # 1 − s(d), seed 003 eq. 4; 1 for d = inf
    score = np.full(n, np.nan)
    score = np.where(kinds == "missing", bits + GONE_BITS, score)
    score = np.where(kinds == "moved", MOVED_WEIGHT * away * bits, score)
    score = np.where(kinds == "new", NEW_BITS, score)
    return np.asarray((1.0 - m) * score, dtype=np.float64)


def ranking(score: ArrayLike) -> NDArray[np.int64]:
    """Indices that order ``score`` from most to least surprising; NaN (unscored) last,
    ties in their original order."""
    s = np.asarray(score, dtype=np.float64)
    key = np.where(np.isnan(s), np.inf, -s)
    return np.asarray(np.argsort(key, kind="stable"), dtype=np.int64)
