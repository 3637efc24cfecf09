"""Changes between the map after one session and the map after another (CONTRACT.md "Diffs").

For an object present after ``before`` (last seen at its place, not missed since):

* active in ``after``: ``moved`` when its place changed by more than the move threshold,
  otherwise unchanged;
* not seen in ``after`` but its place was observed there (inactive): ``missing``;
* its place not observed in ``after`` (unknown): ``unobserved`` — never ``missing``;
* absent from ``after`` altogether (a backward diff: the object was mapped after the
  ``to`` session): ``missing`` only when the caller says that ``to`` observed its place
  (``observed_in_to``, see ``map_update.observed_places``), otherwise ``unobserved``.

An object active in ``after`` that was not present after ``before`` (never mapped, or
believed gone) is ``new``. ``new`` and ``moved`` thus need the ``to`` session to have seen
the object: a change that an intermediate session saw and ``to`` did not confirm is
reported by what ``to`` observed (``missing`` or ``unobserved``), which is what a user
asking "what changed since yesterday?" can act on, and what sim-public's ground truth
counts. A missing object and a new one of another label at the same place are a
replacement, linked by ``replaces`` / ``replaced_by``. The comparison is a lookup over two
stored map states: no session is replayed, so its cost does not depend on how far apart
the sessions are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from app.domain.map_state import MapState, ObjectState

FloatArray = NDArray[np.float64]

CHANGE_TYPES = ("new", "missing", "moved", "unobserved")


class Box(NamedTuple):
    """An object's box in the map frame (a named tuple: a far-apart diff builds thousands)."""

    position: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float


class Change(NamedTuple):
    """One change of the diff document (immutable, cheap to build in bulk)."""

    type: str
    number: int
    label: str
    before: Box | None
    after: Box | None
    probability: float
    distance: float | None = None
    replaces: int | None = None
    replaced_by: int | None = None


@dataclass(frozen=True)
class Diff:
    """The changes, and how many objects fell in each class (contract ``counts``)."""

    changes: tuple[Change, ...]
    counts: dict[str, int]


def diff(
    before: MapState,
    after: MapState,
    move_threshold: float = 0.3,
    replace_radius: float = 0.5,
    observed_in_to: NDArray[np.bool_] | None = None,
) -> Diff:
    """The contract's diff from the map ``before`` to the map ``after``.

    ``observed_in_to`` (len(before),), when given, tells for each object of ``before``
    whether the ``to`` session observed its place; it only matters for objects that
    ``after`` does not contain (diffs backwards in time).
    """
    present_before = before.present
    idx_after = np.searchsorted(after.number, before.number)
    idx_after = np.clip(idx_after, 0, max(len(after) - 1, 0))
    in_after = (
        (after.number[idx_after] == before.number) if len(after) else np.zeros(len(before), bool)
    )
    state_after = np.full(len(before), ObjectState.UNKNOWN, dtype=np.int8)
    state_after[in_after] = after.state[idx_after[in_after]]
    displacement = np.full(len(before), np.inf)
    displacement[in_after] = np.linalg.norm(
        after.position[idx_after[in_after]] - before.position[in_after], axis=1
    )
    active = present_before & in_after & (state_after == ObjectState.ACTIVE)
    moved = active & (displacement > move_threshold)
    unchanged = active & ~moved
    missing = present_before & in_after & (state_after == ObjectState.INACTIVE)
    if observed_in_to is not None:
        missing |= present_before & ~in_after & np.asarray(observed_in_to, dtype=bool)
    unobserved = present_before & ~active & ~missing

    idx_before = np.searchsorted(before.number, after.number)
    idx_before = np.clip(idx_before, 0, max(len(before) - 1, 0))
    known_before = (
        (before.number[idx_before] == after.number) & before.present[idx_before]
        if len(before) else np.zeros(len(after), bool)
    )
    new = (after.state == ObjectState.ACTIVE) & after.present & ~known_before

    rows_missing = np.flatnonzero(missing)
    rows_unobserved = np.flatnonzero(unobserved)
    rows_moved = np.flatnonzero(moved)
    rows_new = np.flatnonzero(new)
    p_missing = np.where(
        in_after[rows_missing],
        after.probability[idx_after[rows_missing]] if len(after) else 0.0,
        before.probability[rows_missing],
    )
    changes: list[Change] = []
    changes += _changes("missing", before, rows_missing, _boxes(before, rows_missing), None,
                        p_missing)
    changes += _changes("unobserved", before, rows_unobserved, _boxes(before, rows_unobserved),
                        None, before.probability[rows_unobserved])
    changes += _changes("moved", before, rows_moved, _boxes(before, rows_moved),
                        _boxes(after, idx_after[rows_moved]),
                        after.probability[idx_after[rows_moved]], displacement[rows_moved])
    changes += _changes("new", after, rows_new, None, _boxes(after, rows_new),
                        after.probability[rows_new])
    changes = _link_replacements(changes, replace_radius)
    counts = {
        "new": int(new.sum()),
        "missing": int(missing.sum()),
        "moved": int(moved.sum()),
        "unobserved": int(unobserved.sum()),
        "unchanged": int(unchanged.sum()),
    }
    return Diff(tuple(changes), counts)


def _boxes(state: MapState, rows: NDArray[np.int64]) -> list[Box]:
    """Boxes of many rows at once (one ``tolist`` per column, not per element)."""
    positions = state.position[rows].tolist()
    sizes = state.size[rows].tolist()
    yaws = state.yaw[rows].tolist()
    return [Box(tuple(p), tuple(s), y) for p, s, y in zip(positions, sizes, yaws, strict=True)]


def _changes(
    kind: str,
    state: MapState,
    rows: NDArray[np.int64],
    before: list[Box] | None,
    after: list[Box] | None,
    probability: FloatArray,
    distance: FloatArray | None = None,
) -> list[Change]:
    numbers = state.number[rows].tolist()
    labels = state.label[rows].tolist()
    probabilities = np.asarray(probability, dtype=np.float64).tolist()
    distances = distance.tolist() if distance is not None else [None] * len(numbers)
    return [
        Change(kind, numbers[k], labels[k], before[k] if before is not None else None,
               after[k] if after is not None else None, probabilities[k], distances[k])
        for k in range(len(numbers))
    ]


def _link_replacements(changes: list[Change], radius: float) -> list[Change]:
    """Pair each missing object with the nearest new one of another label within ``radius``."""
    gone = [c for c in changes if c.type == "missing"]
    came = [c for c in changes if c.type == "new"]
    if not gone or not came:
        return changes
    a = np.array([c.before.position for c in gone if c.before is not None])
    b = np.array([c.after.position for c in came if c.after is not None])
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    same = np.array([g.label for g in gone])[:, None] == np.array([n.label for n in came])[None]
    dist[same | (dist > radius)] = np.inf
    links: dict[int, int] = {}
    taken: set[int] = set()
    for flat in np.argsort(dist, axis=None):
        gi, ni = np.unravel_index(flat, dist.shape)
        if not np.isfinite(dist[gi, ni]):
            break
        if int(gi) in links or int(ni) in taken:
            continue
        links[int(gi)] = int(ni)
        taken.add(int(ni))
    if not links:
        return changes
    replaced_by = {gone[g].number: came[n].number for g, n in links.items()}
    replaces = {v: k for k, v in replaced_by.items()}
    out = []
    for c in changes:
        if c.type == "missing" and c.number in replaced_by:
            c = c._replace(replaced_by=replaced_by[c.number])
        elif c.type == "new" and c.number in replaces:
            c = c._replace(replaces=replaces[c.number])
        out.append(c)
    return out
