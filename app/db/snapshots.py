"""A ``MapState`` to bytes and back, without pickle.

The light part (boxes, probabilities, states) that every diff and listing reads is one
numpy structured array behind a small JSON header (the labels, the next object number),
so loading it is a single ``frombuffer``. The observer sets, the weak sightings and the
patrols, which only the next replay needs, are a separate ``.npz`` (float64, full
precision, so a resumed replay equals a fresh one).
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import fields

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
_WEAK_FIELDS = tuple(f.name for f in fields(WeakSightings))
_PATROL_FIELDS = tuple(f.name for f in fields(Patrols))
VERSION = 5
"""Bumped when the update's state gains columns whose values no default can stand for
(3: the counters of ``absences``, ``since_seen``, ``age`` and ``merged_into``; 4:
``first_seen``, ``sessions`` and the weak sightings; 5: the patrols): a replay never
resumes from an older snapshot (``is_current``), it starts from the first session."""


def _dtype(state: MapState) -> np.dtype:
    columns = [("label_code", "<i4")]
    for name in _LIGHT_FIELDS:
        array = np.asarray(getattr(state, name))
        kind = "<i4" if name in _COUNTS else array.dtype.newbyteorder("<").str
        columns.append((name, kind, array.shape[1:]))
    return np.dtype(columns)


def dump(state: MapState) -> tuple[bytes, bytes]:
    """(light, heavy) blobs of a map state; the heavy one, an ``.npz``, holds the observer
    sets, the weak sightings and the patrols."""
    labels, codes = np.unique(np.asarray(state.label, dtype=str), return_inverse=True)
    dtype = _dtype(state)
    table = np.empty(len(state), dtype=dtype)
    table["label_code"] = codes
    for name in _LIGHT_FIELDS:
        table[name] = getattr(state, name)
    header = json.dumps({
        "version": VERSION, "labels": labels.tolist(), "next_number": int(state.next_number),
        "sessions": int(state.sessions), "dtype": dtype.descr,
    }).encode()
    light = _HEADER.pack(len(header)) + header + table.tobytes()
    heavy = io.BytesIO()
    weak = state.weak
    patrols = state.patrols
    np.savez(heavy, observers=np.asarray(state.observers, dtype=np.float64),
             **{f"weak_{name}": np.asarray(getattr(weak, name)) for name in _WEAK_FIELDS},
             **{f"patrol_{name}": np.asarray(getattr(patrols, name))
                for name in _PATROL_FIELDS})
    return light, heavy.getvalue()


def load(light: bytes, observers: bytes | None = None) -> MapState:
    """The map state; without ``observers`` (the heavy blob) the observer sets are left
    empty (NaN) and the weak sightings and patrols forgotten: what a diff or a listing needs, not
    what a replay needs."""
    (size,) = _HEADER.unpack_from(light)
    header = json.loads(light[_HEADER.size:_HEADER.size + size])
    dtype = np.dtype([tuple(column) for column in header["dtype"]])
    table = np.frombuffer(light, dtype=dtype, offset=_HEADER.size + size)
    empty = MapState.empty()
    values = {
        name: table[name] if name in dtype.names else np.zeros(
            (len(table), *getattr(empty, name).shape[1:]), getattr(empty, name).dtype)
        for name in _LIGHT_FIELDS
    }
    for name in _COUNTS:  # the map's own type again (a contiguous copy: a few µs)
        values[name] = np.asarray(values[name], np.int64)
    names = np.asarray(header["labels"], dtype=str)
    label = names[table["label_code"]] if names.size else np.zeros(len(table), dtype="U1")
    k = empty.observers.shape[1:]
    weak = WeakSightings.empty()
    patrols = Patrols.empty()
    if observers is None:
        obs = np.broadcast_to(np.float64(np.nan), (len(table), *k))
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
