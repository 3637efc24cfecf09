"""The persistent object map of a site after a session, as columnar arrays."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from app.domain.patrols import Patrols
from app.domain.visibility import MAX_OBSERVERS as MAX_OBSERVERS  # re-exported
from app.domain.weak_sightings import WeakSightings

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class ObjectState(IntEnum):
    """Seed 003's per-session states of a mapped object."""

    ACTIVE = 0
    INACTIVE = 1
    UNKNOWN = 2


STATE_NAMES = tuple(s.name.lower() for s in ObjectState)


@dataclass(frozen=True)
class MapState:
    """Every object of a site's map after one session, row-aligned arrays of length N.

    ``number`` is the object's identity within the site; ``position``/``size`` (N, 3)
    metres and ``yaw`` (N,) radians describe its box in the map frame at its last known
    place; ``probability`` (N,) is p(o_i)_m; ``state`` (N,) the ``ObjectState`` in this
    session; ``present`` (N,) whether the object is believed to be at its place (last
    seen there, not missed since); ``observers`` (N, K, 3) camera centres that saw it at
    that place (NaN-padded); ``expected`` and ``hits`` (N,) frames that observed its place
    and frames that detected it in this session; ``confidence`` (N,) its mean detection
    confidence when last seen; ``moved`` (N,) whether this session re-identified it at
    another place; ``total_hits`` (N,) its detections in all sessions; ``departures``
    (N,) how often it was found away from its place; ``absences`` (N,) the sessions in a
    row that looked at its place without finding it (``inactive``) since it was last seen;
    ``since_seen`` and ``age`` (N,) the sessions since it was last seen and since it was
    mapped; ``merged_into`` (N,) the number of the object it turned out to be (a move
    found a session late, ``map_update`` step 7), 0 for an object of its own;
    ``first_seen`` (N,) the session (its ordinal, as ``sessions``) that first sighted it
    at the place where it was mapped, if only weakly (``weak_sightings``); 0 where not
    known (rows of the geometric step).

    Site-wide: ``next_number`` the number of the next new object, ``sessions`` how many
    sessions the map has seen, ``weak`` the sightings of its last sessions too weak to
    map, ``patrols`` where its last sessions looked.
    """

    number: IntArray
    label: NDArray[np.str_]
    position: FloatArray
    size: FloatArray
    yaw: FloatArray
    probability: FloatArray
    state: NDArray[np.int8]
    present: BoolArray
    observers: FloatArray
    expected: IntArray
    hits: IntArray
    confidence: FloatArray
    moved: BoolArray
    total_hits: IntArray
    departures: IntArray
    absences: IntArray
    since_seen: IntArray
    age: IntArray
    merged_into: IntArray
    first_seen: IntArray
    next_number: int = 1
    sessions: int = 0
    weak: WeakSightings = field(default_factory=WeakSightings.empty)
    patrols: Patrols = field(default_factory=Patrols.empty)

    def __len__(self) -> int:
        return int(self.number.shape[0])

    def __repr__(self) -> str:
        return f"MapState({len(self)} objects, {int(self.present.sum())} present)"

    @classmethod
    def rows(cls, n: int, next_number: int, **columns: NDArray[np.generic]) -> MapState:
        """``n`` rows from ``columns``; a column not given is zeros (no observers: NaN),
        so a counter the map grows needs no change where rows are made."""
        values: dict[str, NDArray[np.generic]] = {}
        for name, (dtype, tail) in _COLUMNS.items():
            if name in columns:
                values[name] = columns[name]
            elif name == "observers":
                values[name] = np.full((n, *tail), np.nan)
            else:
                values[name] = np.zeros((n, *tail), dtype)
        return cls(next_number=next_number, **values)  # type: ignore[arg-type]

    def sighted_by(self, session: int) -> BoolArray:
        """Rows (N,) first sighted at their place (``first_seen``: mapped there, or sighted
        too weakly to map and seen there since) by the session of ordinal ``session`` or
        an earlier one. A diff from that session does not call such a row new when it
        was mapped after it (``diff``)."""
        return np.asarray((self.first_seen > 0) & (self.first_seen <= session), dtype=bool)

    @classmethod
    def empty(cls) -> MapState:
        return cls.rows(0, 1, label=np.zeros(0, dtype="U1"))

    def select(self, mask: BoolArray | IntArray) -> MapState:
        """The rows picked by a boolean mask or an index array."""
        return replace(self, **{name: getattr(self, name)[mask] for name in _COLUMNS})

    def concat(self, other: MapState) -> MapState:
        """This map's rows followed by ``other``'s; the larger ``next_number`` is kept,
        and this map's site-wide ``sessions``, ``weak`` and ``patrols``."""
        columns: dict[str, NDArray[np.generic]] = {
            name: np.concatenate([getattr(self, name), getattr(other, name)])
            for name in _COLUMNS if name != "label"}
        columns["label"] = np.concatenate([self.label.astype(str), other.label.astype(str)])
        joined = replace(self, next_number=max(self.next_number, other.next_number))
        return replace(joined, **columns)  # type: ignore[arg-type]


_COLUMNS: dict[str, tuple[type, tuple[int, ...]]] = {
    "number": (np.int64, ()), "label": (np.str_, ()), "position": (np.float64, (3,)),
    "size": (np.float64, (3,)), "yaw": (np.float64, ()), "probability": (np.float64, ()),
    "state": (np.int8, ()), "present": (np.bool_, ()),
    "observers": (np.float64, (MAX_OBSERVERS, 3)), "expected": (np.int64, ()),
    "hits": (np.int64, ()), "confidence": (np.float64, ()), "moved": (np.bool_, ()),
    "total_hits": (np.int64, ()), "departures": (np.int64, ()), "absences": (np.int64, ()),
    "since_seen": (np.int64, ()), "age": (np.int64, ()), "merged_into": (np.int64, ()),
    "first_seen": (np.int64, ()),
}
"""Every row-aligned column of ``MapState``: its dtype and the shape of one row."""


def merge_observers(
    observers: FloatArray, row: IntArray, position: FloatArray, spacing: float = 0.5
) -> FloatArray:
    """Add camera centres ``position`` (M, 3) to the observer sets of objects ``row`` (M,).

    ``observers`` is (N, K, 3), NaN-padded. Centres are deduplicated on a grid of
    ``spacing`` metres; when more than K remain the oldest are dropped, so each set follows
    its object's latest viewpoints. Vectorised over all objects at once.
    """
    n, k, _ = observers.shape
    old_valid = ~np.isnan(observers[..., 0])
    old_row = np.nonzero(old_valid)[0].astype(np.int64)
    rows = np.concatenate([old_row, np.asarray(row, dtype=np.int64)])
    points = np.concatenate([observers[old_valid], np.asarray(position).reshape(-1, 3)])
    out = np.full((n, k, 3), np.nan)
    if rows.size == 0:
        return out
    age = np.arange(rows.size)
    cells = np.floor(points / spacing).astype(np.int64)
    keys = np.column_stack([rows, cells])
    # keep the newest occurrence of each (object, cell)
    _, last = np.unique(keys[::-1], axis=0, return_index=True)
    keep = np.sort(rows.size - 1 - last)
    rows, points, age = rows[keep], points[keep], age[keep]
    order = np.lexsort((-age, rows))
    rows, points = rows[order], points[order]
    start = np.searchsorted(rows, rows, side="left")
    rank = np.arange(rows.size) - start
    fits = rank < k
    out[rows[fits], rank[fits]] = points[fits]
    return out
