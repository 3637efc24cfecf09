"""A ``MapState`` to bytes and back, without pickle.

The light part (boxes, probabilities, states) that every diff and listing reads is its
columns one after the other, each aligned, behind a small JSON header (the labels, the
next object number, where each column starts), so loading it is a ``frombuffer`` per
column, and the diff and the listings read contiguous columns (before version 5 it was
one row-major structured array, whose strided columns a diff copied first; the diff
still splits the (N, 3) positions by axis). The
observer sets, the weak sightings and the patrols, which only the next replay needs, are
a separate ``.npz`` (float64, full precision, so a resumed replay equals a fresh one).
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import fields
from typing import Any

import numpy as np

from app.domain.map_state import MapState
from app.domain.patrols import Patrols
from app.domain.weak_sightings import WeakSightings

_SKIP = ("next_number", "sessions", "weak", "patrols", "observers", "label")
_LIGHT_FIELDS = tuple(f.name for f in fields(MapState) if f.name not in _SKIP)
_COUNTS = ("expected", "hits", "total_hits", "departures", "absences", "since_seen", "age",
           "merged_into", "first_seen")
"""Counters stored as 32-bit integers (exact far beyond any site): every diff and listing
reads the blob, and at 64 bits they were a fifth of its bytes."""
_HEADER = struct.Struct("<I")
_ALIGN = 8
"""Bytes: every column of a light blob starts at a multiple of this (numpy reads aligned
columns faster)."""
_WEAK_FIELDS = tuple(f.name for f in fields(WeakSightings))
_PATROL_FIELDS = tuple(f.name for f in fields(Patrols))
VERSION = 5
"""Bumped when the update's state gains columns whose values no default can stand for
(3: the counters of ``absences``, ``since_seen``, ``age`` and ``merged_into``; 4:
``first_seen``, ``sessions`` and the weak sightings; 5: the patrols, and the light
blob column after column): a replay never
resumes from an older snapshot (``is_current``), it starts from the first session."""


def _columns(state: MapState, labels: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The light blob's columns: the label codes (rows of the sorted, distinct
    ``labels``), then every light field (counters as 32-bit integers), each
    little-endian and contiguous."""
    codes = np.searchsorted(labels, np.asarray(state.label, dtype=str))
    out: list[tuple[str, np.ndarray]] = [("label_code", np.asarray(codes, "<i4").reshape(-1))]
    for name in _LIGHT_FIELDS:
        array = np.asarray(getattr(state, name))
        kind = "<i4" if name in _COUNTS else array.dtype.newbyteorder("<").str
        out.append((name, np.ascontiguousarray(array, dtype=kind)))
    return out


def _padded(size: int) -> int:
    return -size % _ALIGN


def dump(state: MapState) -> tuple[bytes, bytes]:
    """(light, heavy) blobs of a map state; the heavy one, an ``.npz``, holds the observer
    sets, the weak sightings and the patrols."""
    labels = np.unique(np.asarray(state.label, dtype=str))
    columns = _columns(state, labels)
    layout, offset = [], 0
    for name, array in columns:
        layout.append([name, array.dtype.str, list(array.shape[1:]), offset])
        offset += array.nbytes + _padded(array.nbytes)
    header = json.dumps({
        "version": VERSION, "labels": labels.tolist(),
        "next_number": int(state.next_number), "sessions": int(state.sessions),
        "rows": len(state), "columns": layout,
    }).encode()
    header += b" " * _padded(_HEADER.size + len(header))  # the columns start aligned
    parts = [_HEADER.pack(len(header)), header]
    for _, array in columns:
        parts += [array.tobytes(), bytes(_padded(array.nbytes))]
    heavy = io.BytesIO()
    weak = state.weak
    patrols = state.patrols
    np.savez(heavy, observers=np.asarray(state.observers, dtype=np.float64),
             **{f"weak_{name}": np.asarray(getattr(weak, name)) for name in _WEAK_FIELDS},
             **{f"patrol_{name}": np.asarray(getattr(patrols, name))
                for name in _PATROL_FIELDS})
    return b"".join(parts), heavy.getvalue()


def _read_columns(light: bytes, header: dict[str, Any], body: int) -> dict[str, np.ndarray]:
    """The columns of a light blob, as read-only views of it: column after column since
    version 5, one row-major structured array before (strided views)."""
    if "columns" in header:
        n = int(header["rows"])
        out = {}
        for name, kind, tail, offset in header["columns"]:
            dtype = np.dtype(kind)
            count = n * int(np.prod(tail, dtype=np.int64))
            out[name] = np.frombuffer(light, dtype=dtype, count=count,
                                      offset=body + offset).reshape(n, *tail)
        return out
    table = np.frombuffer(light, dtype=np.dtype([tuple(c) for c in header["dtype"]]),
                          offset=body)
    return {name: table[name] for name in table.dtype.names or ()}


def load(light: bytes, observers: bytes | None = None) -> MapState:
    """The map state; without ``observers`` (the heavy blob) the observer sets are left
    empty (NaN) and the weak sightings and patrols forgotten: what a diff or a listing
    needs, not what a replay needs. That light form's columns are read-only views of the
    blob (its counters 32-bit); with ``observers``, the counters are the map's own 64-bit
    integers again."""
    (size,) = _HEADER.unpack_from(light)
    header = json.loads(light[_HEADER.size:_HEADER.size + size])
    columns = _read_columns(light, header, _HEADER.size + size)
    n = len(columns["label_code"])
    empty = MapState.empty()
    values = {
        name: columns[name] if name in columns else np.zeros(
            (n, *getattr(empty, name).shape[1:]), getattr(empty, name).dtype)
        for name in _LIGHT_FIELDS
    }
    if observers is not None or "columns" not in header:
        for name in _COUNTS:  # the map's own type again (a contiguous copy: a few µs)
            values[name] = np.asarray(values[name], np.int64)
    names = np.asarray(header["labels"], dtype=str)
    label = names[columns["label_code"]] if names.size else np.zeros(n, dtype="U1")
    k = empty.observers.shape[1:]
    weak = WeakSightings.empty()
    patrols = Patrols.empty()
    if observers is None:
        obs = np.broadcast_to(np.float64(np.nan), (n, *k))
    elif observers[:2] == b"PK":  # an .npz: observers, weak sightings (and patrols)
        with np.load(io.BytesIO(observers), allow_pickle=False) as heavy:
            obs = heavy["observers"].astype(np.float64)
            weak = WeakSightings(**{name: heavy[f"weak_{name}"] for name in _WEAK_FIELDS})
            if "patrol_session" in heavy:  # version 5
                patrols = Patrols(**{name: heavy[f"patrol_{name}"] for name in _PATROL_FIELDS})
    else:  # before version 4, the observers alone (read by a diff until the next replay)
        obs = np.load(io.BytesIO(observers), allow_pickle=False).astype(np.float64)
    return MapState(next_number=int(header["next_number"]), label=label, observers=obs,
                    sessions=int(header.get("sessions", 0)), weak=weak, patrols=patrols,
                    **values)


def dump_array(values: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, values, allow_pickle=False)
    return buffer.getvalue()


def load_array(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)


def is_current(light: bytes) -> bool:
    """Whether a light blob was written by this ``VERSION`` (a replay may resume from it)."""
    (size,) = _HEADER.unpack_from(light)
    return int(json.loads(light[_HEADER.size:_HEADER.size + size]).get("version", 0)) == VERSION
