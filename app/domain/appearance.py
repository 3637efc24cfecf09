"""Appearance models of geometric objects, kept across sessions (seed 001 section III-B).

"Object Persistence in 3D for Home Robots", section III-B: each view of a changed region
is described by a global shape descriptor (VFH there); new views are matched by nearest
neighbour to *all* stored views of the known objects, with a threshold on the distance,
and the model of an object recognised again is updated, so that it grows as the object is
seen from new sides. We match a new cluster only against objects believed gone: one
that is still in its place cannot have moved, and our descriptor does not tell one small
box from another of similar size. Here a model
is the set of view descriptors (``app.geometry.descriptors``: mean FPFH, D2 histogram,
box extents) of one map object, by its number; beside them, per object, how many
sessions in a row looked at its place without seeing it (``absent``), which retires latent
geometry (``geometric_objects``).

The models are a function of the session log: each session's ``Sighting`` rows (which
object geometry saw, where, and the view it added) are stored with the session's results,
and the models before a session are rebuilt from the sightings of the sessions before it,
in session order.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_VIEWS = 8
"""Views kept per object: the newest, when more were novel (a bounded model)."""
NOVEL_DISTANCE = 0.2
"""A view closer than this to a stored one adds nothing (views of one side of one YCB
object lie within 0.1-0.7 of each other, ``candidates.ChangeParams.match_distance``)."""
ABSENT = "absent"
"""The kind of sighting of an object whose place the session observed without seeing it."""


@dataclass(frozen=True)
class Sighting:
    """Geometry saw object ``number`` in one session: ``kind`` (``new``, ``moved``,
    ``seen``, ``latent``, ``gone``, ``confirmed`` / ``confirmed_missing`` — a labelled
    object a new / missing cluster coincides with — or ``absent``: its place observed,
    the object not seen), the cluster's box (``center``/``size`` (3,), ``yaw``) and its
    point count, ``views``, the descriptors it added to the model (none: nothing new),
    and ``sample``, a bounded sample (S, 3) of the cluster's points (None: none kept)."""

    number: int
    kind: str
    center: FloatArray
    size: FloatArray
    yaw: float
    points: int = 0
    views: tuple[FloatArray, ...] = ()
    sample: FloatArray | None = None


@dataclass(frozen=True)
class AppearanceModels:
    """Per object number: its stored views (V, D), and ``absent``, how many sessions
    since its last other sighting had an ``absent`` one (objects with none: 0)."""

    views: Mapping[int, FloatArray] = field(default_factory=dict)
    absent: Mapping[int, int] = field(default_factory=dict)

    def distances(self, descriptors: FloatArray, numbers: IntArray) -> FloatArray:
        """(K, N) nearest-view distance from each descriptor to each object's model;
        inf where the object has no view or the descriptor is unknown (NaN)."""
        d = np.asarray(descriptors, np.float64).reshape(len(descriptors), -1)
        out = np.full((len(d), len(numbers)), np.inf)
        for n, number in enumerate(np.asarray(numbers).tolist()):
            views = self.views.get(int(number))
            if views is None or not len(views) or views.shape[1] != d.shape[1]:
                continue
            diff = d[:, None, :] - views[None, :, :]
            near = np.sqrt(np.sum(diff * diff, axis=2)).min(axis=1)
            out[:, n] = np.where(np.isnan(near), np.inf, near)
        return out

    def novel(self, number: int, view: FloatArray | None,
              pending: tuple[FloatArray, ...] = ()) -> bool:
        """Whether ``view`` shows the object from a side its model lacks, the model with
        the ``pending`` views of this session added (not stored yet)."""
        if view is None or not np.all(np.isfinite(view)):
            return False
        stored = self.views.get(number)
        if pending:
            stored = _stacked(stored, pending)
        if stored is None or not len(stored):
            return True
        dist = float(np.sqrt(np.sum((stored - view) ** 2, axis=1)).min())
        return dist > NOVEL_DISTANCE

    def with_sightings(self, sightings: Iterable[Sighting]) -> AppearanceModels:
        """The models after the next session saw ``sightings`` (views appended, the
        oldest dropped past ``MAX_VIEWS``; ``absent`` counted, or reset by any other)."""
        views = dict(self.views)
        absent = dict(self.absent)
        for s in sightings:
            count_absent(absent, s.number, s.kind)
            if s.views:
                views[s.number] = _stacked(views.get(s.number), s.views)
        return AppearanceModels(views, absent)


def count_absent(absent: dict[int, int], number: int, kind: str) -> None:
    """``absent`` after one more sighting of ``number``: one more ``absent``, or none
    since this one (the same rule for a run's models and those rebuilt from the log)."""
    if kind == ABSENT:
        absent[number] = absent.get(number, 0) + 1
    else:
        absent.pop(number, None)


def _stacked(old: FloatArray | None, views: tuple[FloatArray, ...]) -> FloatArray:
    """``old`` (V, D) with ``views`` appended, the newest ``MAX_VIEWS`` kept."""
    rows = np.stack([np.asarray(v, np.float64) for v in views])
    if old is not None and len(old) and old.shape[1] == rows.shape[1]:
        rows = np.vstack([old, rows])
    out: FloatArray = rows[-MAX_VIEWS:]
    return out


def match_to_models(
    models: AppearanceModels, descriptors: FloatArray, numbers: IntArray,
    max_distance: float,
) -> list[tuple[int, int]]:
    """One-to-one pairs (descriptor row, object row) of new clusters and the objects whose
    model they match within ``max_distance``: the assignment of least total distance
    (scipy ``linear_sum_assignment``), as ``descriptors.match`` does for one session
    pair; a cluster like no model stays new (seed 001 III-C, case 4)."""
    if not len(descriptors) or not len(numbers):
        return []
    cost = models.distances(descriptors, numbers)
    usable = cost <= max_distance
    if not usable.any():
        return []
    big = max_distance * 10.0 + 1.0
    rows, cols = linear_sum_assignment(np.where(usable, cost, big))
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if usable[i, j]]
