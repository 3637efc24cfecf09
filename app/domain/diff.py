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
believed gone) is ``new``, unless it was mapped since at the place where ``before`` or
an earlier session had sighted it, too weakly to map (``MapState.first_seen``): it was
there. ``new`` and ``moved`` thus need the ``to`` session to have seen the object: a
change that an intermediate session saw and ``to`` did not confirm is reported by what
``to`` observed (``missing`` or ``unobserved``), which is what a user asking "what
changed since yesterday?" can act on, and what sim-public's ground truth counts. A
missing object and a new one of another label at the same place are a replacement,
linked by ``replaces`` / ``replaced_by``. The comparison is a lookup over two stored map
states: no session is replayed, so its cost does not depend on how far apart the
sessions are. An object that one of the two maps holds as merged into another (a move
found a session late) is read as that other object in both.

The result is column-wise (``ChangeRows``: one index array per change type into the two
map states), so the document of a diff with thousands of changes is built from a few
array slices rather than from one Python object per change; ``Diff.changes`` builds the
per-change named tuples only when someone asks for them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from app.domain.geometric_objects import UNKNOWN_LABEL
from app.domain.map_state import MapState, ObjectState

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

CHANGE_TYPES = ("new", "missing", "moved", "unobserved")
NO_LINK = -1
"""``ChangeRows.replaced_by`` / ``replaces`` of a change without a replacement."""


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
class ChangeRows:
    """The changes of a diff, column-wise, in document order: missing, unobserved, moved,
    new (each in object-number order).

    ``missing``, ``unobserved`` and ``moved`` are rows of ``before`` (the object and its
    ``before`` box); ``moved_to`` the rows of the moved objects in ``after`` and ``new``
    rows of ``after`` (their ``after`` box). ``*_probability`` are the probabilities the
    document reports, ``moved_distance`` how far each moved object went;
    ``missing_replaced_by`` / ``new_replaces`` the object number of the replacement's
    other half, or ``NO_LINK``.
    """

    before: MapState
    after: MapState
    missing: IntArray
    missing_probability: FloatArray
    missing_replaced_by: IntArray
    unobserved: IntArray
    unobserved_probability: FloatArray
    moved: IntArray
    moved_to: IntArray
    moved_probability: FloatArray
    moved_distance: FloatArray
    new: IntArray
    new_probability: FloatArray
    new_replaces: IntArray
    counts: dict[str, int]

    def __len__(self) -> int:
        return len(self.missing) + len(self.unobserved) + len(self.moved) + len(self.new)


@dataclass(frozen=True)
class Diff:
    """The changes, and how many objects fell in each class (contract ``counts``)."""

    rows: ChangeRows

    @property
    def counts(self) -> dict[str, int]:
        return self.rows.counts

    @cached_property
    def changes(self) -> tuple[Change, ...]:
        """One named tuple per change, in document order (built on first use)."""
        return _changes_of(self.rows)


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
    return Diff(diff_rows(before, after, move_threshold, replace_radius, observed_in_to))


def diff_rows(
    before: MapState,
    after: MapState,
    move_threshold: float = 0.3,
    replace_radius: float = 0.5,
    observed_in_to: NDArray[np.bool_] | None = None,
) -> ChangeRows:
    """``diff`` as index arrays (see ``ChangeRows``); same arguments."""
    before, after = _as_merged(before, after)
    nb, na = len(before), len(after)
    m = min(nb, na)
    bc, ac = _columns(before), _columns(after)
    common_b: slice | IntArray
    common_a: slice | IntArray
    to_after: IntArray | None
    if np.array_equal(bc.number[:m], ac.number[:m]):
        # objects are only ever added and rows are in number order: the objects both maps
        # hold are the first m rows of each (every forward and backward diff of one site)
        common_b = common_a = slice(0, m)
        to_after = None  # row i of before is row i of after
        in_after = np.zeros(nb, bool)
        in_after[:m] = True
        in_before = np.zeros(na, bool)
        in_before[:m] = True
        known_before = np.zeros(na, bool)
        known_before[:m] = bc.present[:m]
    else:
        idx = np.clip(np.searchsorted(ac.number, bc.number), 0, max(na - 1, 0))
        in_after = (ac.number[idx] == bc.number) if na else np.zeros(nb, bool)
        common_b = np.flatnonzero(in_after)
        to_after = idx
        common_a = idx[common_b]
        back = np.clip(np.searchsorted(bc.number, ac.number), 0, max(nb - 1, 0))
        in_before = (bc.number[back] == ac.number) if nb else np.zeros(na, bool)
        known_before = in_before & bc.present[back] if nb else np.zeros(na, bool)

    def in_to(rows: IntArray) -> IntArray:
        """Rows of ``after`` of these rows of ``before`` (all of them in ``after``)."""
        return rows if to_after is None else to_after[rows]

    present_before = bc.present
    state_after = np.full(nb, ObjectState.UNKNOWN, dtype=np.int8)
    state_after[common_b] = ac.state[common_a]
    displacement = np.full(nb, np.inf)
    displacement[common_b] = _distances(bc.position, common_b, ac.position, common_a)
    active = present_before & (state_after == ObjectState.ACTIVE)
    moved = active & (displacement > move_threshold)
    unchanged = active & ~moved
    # a backward diff: an object mapped after ``to`` that ``to`` or an earlier session had
    # sighted at its place (too weakly to map then) was there
    there = ~in_after & before.sighted_by(after.sessions)
    missing = present_before & (state_after == ObjectState.INACTIVE)
    if observed_in_to is not None:
        missing |= present_before & ~in_after & np.asarray(observed_in_to, dtype=bool) & ~there
    # latent geometry (``geometric_objects``) is not reported until it is gone or moves
    unobserved = present_before & ~active & ~missing & ~_latent(before) & ~there
    # nor is an object mapped since that ``from`` had sighted there, too weakly to map
    new = ((ac.state == ObjectState.ACTIVE) & ac.present & ~known_before
           & ~(~in_before & after.sighted_by(before.sessions)))

    rows_missing = np.flatnonzero(missing)
    rows_unobserved = np.flatnonzero(unobserved)
    rows_moved = np.flatnonzero(moved)
    rows_new = np.flatnonzero(new)
    # a missing object still in `after` has the probability `after` gives it
    p_missing = np.array(before.probability[rows_missing], dtype=np.float64)
    still = in_after[rows_missing]
    p_missing[still] = after.probability[in_to(rows_missing[still])]
    moved_to = in_to(rows_moved)
    replaced_by, replaces = _link_replacements(
        before.position[rows_missing], before.label[rows_missing],
        after.position[rows_new], after.label[rows_new], replace_radius,
    )
    return ChangeRows(
        before=before,
        after=after,
        missing=rows_missing,
        missing_probability=p_missing,
        missing_replaced_by=_numbers(after.number[rows_new], replaced_by),
        unobserved=rows_unobserved,
        unobserved_probability=np.asarray(before.probability[rows_unobserved], np.float64),
        moved=rows_moved,
        moved_to=moved_to,
        moved_probability=np.asarray(after.probability[moved_to], np.float64),
        moved_distance=displacement[rows_moved],
        new=rows_new,
        new_probability=np.asarray(after.probability[rows_new], np.float64),
        new_replaces=_numbers(before.number[rows_missing], replaces),
        counts={
            "new": int(rows_new.size),
            "missing": int(rows_missing.size),
            "moved": int(rows_moved.size),
            "unobserved": int(rows_unobserved.size),
            "unchanged": int(np.count_nonzero(unchanged)),
        },
    )


_SHOWN = ("position", "size", "yaw", "present", "state", "probability")


def _as_merged(before: MapState, after: MapState) -> tuple[MapState, MapState]:
    """The two maps as one of them knows the other: a row that one map says was merged
    into an older object (a move found a session late, ``map_update``) is that object
    in the other map too, at the row's place, so that neither is reported for it. In
    the session of the merge the old object's state is that of its new place; against a
    ``before`` that knew neither the young row nor the merge (the object at its old
    place), that session's look at the old place counts: not seen at the new place, the
    object is ``inactive`` there (the contract's ``missing`` when only the old place was
    observed). Several rows merged into one object: the last one's place is taken."""
    young, old, _ = _aliases(before, after)
    if young.size:
        before = _alias(before, young, old)
    young, old, _ = _aliases(after, before)
    if young.size:
        after = _alias(after, young, old)
    gone = _found_gone(before, after)
    if gone.size:
        state = np.array(after.state, copy=True)
        state[gone] = np.where(state[gone] == ObjectState.UNKNOWN, ObjectState.INACTIVE,
                               state[gone])
        after = replace(after, state=state)
    return before, after


def _found_gone(before: MapState, after: MapState) -> IntArray:
    """Rows of ``after`` (the session of a merge) of old objects that ``before`` holds at
    their old place: it has neither the young row nor the merge."""
    young = np.flatnonzero((after.merged_into != 0) & after.moved)
    if not young.size:
        return np.zeros(0, np.int64)
    if len(before):
        at = np.searchsorted(before.number, after.number[young]).clip(0, len(before) - 1)
        young = young[before.number[at] != after.number[young]]
    old = np.searchsorted(after.number, after.merged_into[young])
    return np.asarray(old[after.moved[old]], np.int64)


def _aliases(state: MapState, other: MapState) -> tuple[IntArray, IntArray, IntArray]:
    """Rows (young, old) of ``state`` that ``other`` says are one object, and the young
    rows in ``other``: those ``other`` merged and ``state`` holds apart."""
    merged = np.flatnonzero(other.merged_into)
    none = np.zeros(0, np.int64)
    if not merged.size or not len(state):
        return none, none, none
    numbers, into = other.number[merged], other.merged_into[merged]
    last = len(state) - 1
    at = np.searchsorted(state.number, numbers).clip(0, last)
    at_into = np.searchsorted(state.number, into).clip(0, last)
    held = ((state.number[at] == numbers) & (state.number[at_into] == into)
            & (state.merged_into[at] == 0))
    return at[held], at_into[held], merged[held]


def _alias(state: MapState, young: IntArray, old: IntArray) -> MapState:
    """``state`` with the old objects at their young rows' places, the young rows gone."""
    cols: dict[str, Any] = {name: np.array(getattr(state, name), copy=True) for name in _SHOWN}
    for column in cols.values():
        column[old] = column[young]
    cols["present"][young] = False
    cols["state"][young] = ObjectState.UNKNOWN
    return replace(state, **cols)


def _latent(state: MapState) -> BoolArray:
    """``geometric_objects.is_latent``, testing labels only where no hit was counted."""
    out: BoolArray = np.asarray(state.total_hits == 0, dtype=bool)
    rows = np.flatnonzero(out)
    out[rows] = state.label[rows] == UNKNOWN_LABEL
    return out


def _link_replacements(
    gone: FloatArray, gone_label: NDArray[np.str_], came: FloatArray,
    came_label: NDArray[np.str_], radius: float,
) -> tuple[IntArray, IntArray]:
    """Pair each missing object with the nearest new one of another label within ``radius``
    (greedily, nearest pairs first): for each missing one the index of its new one, and for
    each new one the index of its missing one, or -1."""
    replaced_by = np.full(len(gone), -1, np.int64)
    replaces = np.full(len(came), -1, np.int64)
    if not len(gone) or not len(came):
        return replaced_by, replaces
    dist = np.linalg.norm(gone[:, None] - came[None], axis=2)
    same = gone_label[:, None] == came_label[None]
    dist[same | (dist > radius)] = np.inf
    order = np.argsort(dist, axis=None)
    finite = int(np.count_nonzero(np.isfinite(dist)))
    for flat in order[:finite].tolist():
        gi, ni = divmod(flat, dist.shape[1])
        if replaced_by[gi] >= 0 or replaces[ni] >= 0:
            continue
        replaced_by[gi] = ni
        replaces[ni] = gi
    return replaced_by, replaces


@dataclass(frozen=True)
class _Columns:
    """The columns of a map state that a diff reads in full, contiguous. Those of a stored
    snapshot are strided, unaligned views of one record array, on which a numpy operation
    is slower than the copy made here."""

    number: IntArray
    present: BoolArray
    state: NDArray[np.int8]
    position: tuple[FloatArray, FloatArray, FloatArray]


def _columns(state: MapState) -> _Columns:
    c = np.ascontiguousarray
    p = state.position
    return _Columns(c(state.number), c(state.present), c(state.state),
                    (c(p[:, 0]), c(p[:, 1]), c(p[:, 2])))


def _distances(
    p: tuple[FloatArray, FloatArray, FloatArray], rows_p: slice | IntArray,
    q: tuple[FloatArray, FloatArray, FloatArray], rows_q: slice | IntArray,
) -> FloatArray:
    """``np.linalg.norm(q[rows_q] - p[rows_p], axis=1)`` one coordinate at a time: the same
    sums in the same order (bit for bit), without (N, 3) temporaries."""
    d = q[0][rows_q] - p[0][rows_p]
    s = d * d
    d = q[1][rows_q] - p[1][rows_p]
    s += d * d
    d = q[2][rows_q] - p[2][rows_p]
    s += d * d
    return np.sqrt(s, out=s)


def _numbers(numbers: IntArray, picks: IntArray) -> IntArray:
    """``numbers[picks]`` where a pick is >= 0, ``NO_LINK`` where it is -1."""
    out = np.full(len(picks), NO_LINK, np.int64)
    linked = picks >= 0
    out[linked] = numbers[picks[linked]]
    return out


def _boxes(state: MapState, rows: IntArray) -> list[Box]:
    """Boxes of many rows at once (one ``tolist`` per column, not per element)."""
    positions = state.position[rows].tolist()
    sizes = state.size[rows].tolist()
    yaws = state.yaw[rows].tolist()
    return [Box(tuple(p), tuple(s), y) for p, s, y in zip(positions, sizes, yaws, strict=True)]


def _links(values: IntArray) -> list[int | None]:
    return [None if v == NO_LINK else v for v in values.tolist()]


def _group(
    kind: str,
    state: MapState,
    rows: IntArray,
    before: list[Box] | None,
    after: list[Box] | None,
    probability: FloatArray,
    distance: FloatArray | None = None,
    replaces: IntArray | None = None,
    replaced_by: IntArray | None = None,
) -> list[Change]:
    n = len(rows)
    none: list[None] = [None] * n
    return [
        Change(kind, *fields) for fields in zip(
            state.number[rows].tolist(), state.label[rows].tolist(),
            before if before is not None else none, after if after is not None else none,
            probability.tolist(), distance.tolist() if distance is not None else none,
            _links(replaces) if replaces is not None else none,
            _links(replaced_by) if replaced_by is not None else none, strict=True,
        )
    ]


def _changes_of(r: ChangeRows) -> tuple[Change, ...]:
    """The per-change named tuples of ``ChangeRows``, in document order."""
    b, a = r.before, r.after
    return (
        *_group("missing", b, r.missing, _boxes(b, r.missing), None, r.missing_probability,
                replaced_by=r.missing_replaced_by),
        *_group("unobserved", b, r.unobserved, _boxes(b, r.unobserved), None,
                r.unobserved_probability),
        *_group("moved", b, r.moved, _boxes(b, r.moved), _boxes(a, r.moved_to),
                r.moved_probability, r.moved_distance),
        *_group("new", a, r.new, None, _boxes(a, r.new), r.new_probability,
                replaces=r.new_replaces),
    )
