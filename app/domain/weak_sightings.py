"""Sightings too weak to map, remembered for a few sessions.

The permanence filter (``permanence``) maps an object only on consistent evidence, so an
object the detector caught once or twice in a patrol stays out of the map. When a later
patrol sees it well and maps it, it is not *new*: the earlier patrol saw it there, weakly.
Without a memory of that sighting, the diff between the two patrols reports a new object
where nothing changed (on 43 generated scenarios, 50 of the 56 false ``new`` at objects
that had stayed put were such objects). ``WeakSightings`` keeps the session objects that
permanence rejected (label, box, confidence, the cameras that saw it, and the first and
last session that saw them there) for ``memory`` sessions after they were last seen, or
until a patrol looks at the place and finds nothing there (the map update's test for an
expected object); the map update asks it, for each object it maps, since when something
of its label and size was sighted at its place (``pairs``), so that evidence runs
unbroken from that session to the mapping one. They never make a map object on their
own: a coincident false positive in two patrols would. In a session of boxes lifted
from depth a sighting may be a piece of the object (a couch cut by the image border in
every frame of a patrol, tracked but never placed), so there every sighting is paired by
place (its centre inside the object's box, grown) rather than by size, earliest first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.geometry import ball_pairs, extents_similar, points_in_boxes
from app.domain.tracking import assign_sparse
from app.domain.visibility import MAX_OBSERVERS

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# in ``pairs`` with a margin: one session earlier outweighs any distance inside a home
_EARLIER = 100.0


@dataclass(frozen=True)
class WeakSightings:
    """Row-aligned (W,): ``label``, ``center`` / ``size`` (W, 3) metres in the map frame,
    ``confidence``, ``observers`` (W, K, 3) the camera centres that saw it (NaN-padded, as
    ``MapState.observers``), and ``first`` / ``last`` the ordinals (``MapState.sessions``)
    of the first and the last session that sighted it there."""

    label: NDArray[np.str_]
    center: FloatArray
    size: FloatArray
    confidence: FloatArray
    observers: FloatArray
    first: IntArray
    last: IntArray

    def __len__(self) -> int:
        return int(self.first.shape[0])

    @classmethod
    def empty(cls) -> WeakSightings:
        return cls(np.zeros(0, dtype="U1"), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                   np.zeros((0, MAX_OBSERVERS, 3)), np.zeros(0, np.int64),
                   np.zeros(0, np.int64))

    def select(self, mask: BoolArray | IntArray) -> WeakSightings:
        return WeakSightings(self.label[mask], self.center[mask], self.size[mask],
                             self.confidence[mask], self.observers[mask], self.first[mask],
                             self.last[mask])

    def pairs(self, label: NDArray[np.str_], center: FloatArray, size: FloatArray,
              radius: float, max_size_ratio: float, yaw: FloatArray | None = None,
              margin: float | None = None) -> tuple[IntArray, IntArray]:
        """Pairs (i, w): box i (label, centre, extents) and a remembered sighting w of its
        label within ``radius`` whose extents are within ``max_size_ratio``, one to one,
        least total distance.

        With a ``margin`` (a session of boxes lifted from depth, whose sightings include
        pieces of an object: a couch cut by the image border), w is paired with box i
        when its centre lies inside box i (``yaw``) grown by ``margin`` on every side,
        whatever its extents, and the earliest sighting is preferred: evidence of the
        object runs from the first session that saw any of it."""
        none = np.zeros(0, np.int64)
        if len(self) == 0 or len(label) == 0:
            return none, none
        center, size = np.asarray(center, np.float64), np.asarray(size, np.float64)
        if margin is None:
            i, w = ball_pairs(cKDTree(self.center), center, radius)
            keep = (self.label[w] == np.asarray(label)[i]) & extents_similar(
                size[i], self.size[w], max_size_ratio)
        else:
            grown = size + 2.0 * margin
            i, w = ball_pairs(cKDTree(self.center), center,
                              float(0.5 * np.linalg.norm(grown, axis=1).max()))
            turned = np.zeros(len(label)) if yaw is None else np.asarray(yaw, np.float64)
            keep = (self.label[w] == np.asarray(label)[i]) & points_in_boxes(
                self.center[w], center[i], grown[i], turned[i])
        i, w = i[keep], w[keep]
        cost = np.linalg.norm(center[i] - self.center[w], axis=1)
        if margin is not None:
            cost = cost + _EARLIER * self.first[w]
        return assign_sparse(i, w, cost, len(label), len(self))

    def update(self, session: int, label: NDArray[np.str_], center: FloatArray,
               size: FloatArray, confidence: FloatArray, observers: FloatArray,
               claimed: IntArray, seen_empty: BoolArray, radius: float,
               max_size_ratio: float, memory: int, yaw: FloatArray | None = None,
               margin: float | None = None) -> WeakSightings:
        """After session ``session``: the sightings ``claimed`` by a mapped object are
        dropped; this session's weak boxes (with the cameras that saw them, ``observers``)
        refresh the remembered sighting at their place (keeping its ``first``) or are
        added; a sighting whose place the session looked at and found empty
        (``seen_empty``, (W,)) and did not sight again is dropped, and one last made
        ``memory`` sessions ago or more is forgotten. ``yaw`` and ``margin``: as in
        ``pairs``."""
        i, w = self.pairs(label, center, size, radius, max_size_ratio, yaw, margin)
        last = self.last.copy()
        last[w] = session
        kept = ~np.asarray(seen_empty, dtype=bool)
        kept[w] = True
        kept[claimed] = False
        fresh = np.ones(len(label), bool)
        fresh[i] = False
        n = int(fresh.sum())
        joined = WeakSightings(
            np.concatenate([self.label.astype(str), np.asarray(label, dtype=str)[fresh]]),
            np.concatenate([self.center, np.asarray(center, np.float64)[fresh]]),
            np.concatenate([self.size, np.asarray(size, np.float64)[fresh]]),
            np.concatenate([self.confidence, np.asarray(confidence, np.float64)[fresh]]),
            np.concatenate([self.observers, np.asarray(observers, np.float64)[fresh]]),
            np.concatenate([self.first, np.full(n, session, np.int64)]),
            np.concatenate([last, np.full(n, session, np.int64)]),
        )
        alive = np.concatenate([kept, np.ones(n, bool)]) & (joined.last > session - memory)
        return joined.select(alive)
