"""A ``MapState`` to bytes and back, in numpy's ``.npz`` format (no pickle).

The snapshot is split in two: the light part (boxes, probabilities, states) that every diff
and object listing reads, and the observer sets that only the next replay needs.
"""

from __future__ import annotations

import io
from dataclasses import fields, replace

import numpy as np

from app.domain.map_state import MapState

_LIGHT_FIELDS = tuple(
    f.name for f in fields(MapState) if f.name not in ("next_number", "observers", "label")
)


def dump(state: MapState) -> tuple[bytes, bytes]:
    """(light, observers) blobs of a map state."""
    labels, codes = np.unique(np.asarray(state.label, dtype=str), return_inverse=True)
    light = io.BytesIO()
    np.savez(
        light,
        next_number=np.int64(state.next_number),
        label_names=labels.astype("U64"),
        label_codes=codes.astype(np.int32),
        **{name: getattr(state, name) for name in _LIGHT_FIELDS},
    )
    heavy = io.BytesIO()
    np.save(heavy, state.observers.astype(np.float32), allow_pickle=False)
    return light.getvalue(), heavy.getvalue()


def load(light: bytes, observers: bytes | None = None) -> MapState:
    """The map state; without ``observers`` the observer sets are left empty (NaN)."""
    empty = MapState.empty()
    with np.load(io.BytesIO(light), allow_pickle=False) as data:
        values = {
            name: data[name] if name in data else getattr(empty, name) for name in _LIGHT_FIELDS
        }
        names = data["label_names"]
        label = names[data["label_codes"]] if names.size else np.zeros(0, dtype="U1")
        state = MapState(
            next_number=int(data["next_number"]),
            label=label,
            observers=np.zeros((0, *empty.observers.shape[1:])),
            **values,
        )
    if observers is not None:
        obs = np.load(io.BytesIO(observers), allow_pickle=False).astype(np.float64)
    else:
        obs = np.full((len(state), *empty.observers.shape[1:]), np.nan)
    return replace(state, observers=obs)


def dump_array(values: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, values, allow_pickle=False)
    return buffer.getvalue()


def load_array(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)
