"""JSON documents of the contract, built from stored records and map states."""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

from app.db.models import Alarm, Job, SessionRecord, Site
from app.domain.diff import NO_LINK, Box, Change, ChangeRows, Diff
from app.domain.map_state import STATE_NAMES, MapState


def rfc3339(value: Any) -> str | None:
    if value is None:
        return None
    return str(value.isoformat().replace("+00:00", "Z"))


def object_id(number: int) -> str:
    return str(int(number))


def parse_object_id(value: str) -> int | None:
    return int(value) if value.isdigit() and len(value) < 19 else None


def site_doc(site: Site) -> dict[str, Any]:
    return {
        "id": site.id, "name": site.name, "move_threshold": site.move_threshold,
        "created_at": rfc3339(site.created_at),
    }


def session_ref(record: SessionRecord) -> dict[str, Any]:
    return {"id": record.id, "name": record.name, "started_at": rfc3339(record.started_at)}


def session_doc(record: SessionRecord, counts: dict[str, Any] | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "id": record.id,
        "name": record.name,
        "robot": record.robot,
        "started_at": rfc3339(record.started_at),
        "ended_at": rfc3339(record.ended_at),
        "uploaded_at": rfc3339(record.uploaded_at),
        "status": record.status,
        "error": record.error,
        "frames": record.n_frames,
        "detections": record.n_detections,
        "source": record.source,
    }
    if counts is not None:
        doc["counts"] = counts
    return doc


def job_doc(job: Job) -> dict[str, Any]:
    return {
        "id": job.id,
        "site": job.site_id,
        "kind": job.kind,
        "status": job.status,
        "progress": round(float(job.progress), 4),
        "session_id": job.session_id,
        "error": job.error,
        "attempts": job.attempts,
        "created_at": rfc3339(job.created_at),
        "started_at": rfc3339(job.started_at),
        "finished_at": rfc3339(job.finished_at),
        "result": job.result,
    }


def _box(box: Box | None) -> dict[str, Any] | None:
    """A box to 0.1 mm and 1e-4 rad, as ``objects_doc`` and the diff's other paths write it."""
    if box is None:
        return None
    return {"position": [round(v, 4) for v in box.position],
            "size": [round(v, 4) for v in box.size], "yaw": round(box.yaw, 4)}


def change_doc(change: Change) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "type": change.type,
        "object_id": object_id(change.number),
        "label": change.label,
        "before": _box(change.before),
        "after": _box(change.after),
        "probability": round(change.probability, 4),
    }
    if change.distance is not None:
        doc["distance"] = round(change.distance, 4)
    if change.replaces is not None:
        doc["replaces"] = object_id(change.replaces)
    if change.replaced_by is not None:
        doc["replaced_by"] = object_id(change.replaced_by)
    return doc


def diff_doc(site_id: str, before: SessionRecord, after: SessionRecord, d: Diff) -> dict[str, Any]:
    """The contract's diff document: ``change_doc`` of every change, built column-wise."""
    return {
        "site": site_id,
        "from": session_ref(before),
        "to": session_ref(after),
        "changes": changes_doc(d.rows, site_id, before.id, after.id),
        "counts": dict(d.counts),
    }


_HALF_WAY = 1e-6  # |fraction - 0.5| of x * 1e4 below which numpy and round() may disagree
_EXACT_BELOW = 1e9  # |x * 1e4| below which x * 1e4 is within _HALF_WAY / 16 of its exact value


def rounded4(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each value as ``round(v, 4)`` gives it, vectorised, in an array of the same shape.

    ``round`` takes the decimal nearest to the exact value, numpy's ``rint(x * 1e4) / 1e4``
    the one nearest to the product rounded to a double; both then convert the decimal to
    its nearest double. They pick the same decimal unless the product lies within rounding
    error of a half-way point (or is huge, or not finite): those few go through ``round``.
    """
    x = np.asarray(values, dtype=np.float64)
    flat = x.ravel()
    with np.errstate(invalid="ignore", over="ignore"):
        scaled = flat * 1e4
        out = np.rint(scaled) / 1e4
        sure = (np.abs(scaled) < _EXACT_BELOW) & (
            np.abs(scaled - np.floor(scaled) - 0.5) > _HALF_WAY)
    for i in np.flatnonzero(~sure).tolist():
        out[i] = round(float(flat[i]), 4)
    return out.reshape(x.shape)


def round4(values: NDArray[np.float64]) -> list[float]:
    """``[round(v, 4) for v in values]``, vectorised (``rounded4``)."""
    return rounded4(values).tolist()  # type: ignore[no-any-return]


def _box_docs(state: MapState, rows: NDArray[np.int64]) -> list[dict[str, Any]]:
    """``_box`` of many rows: one ``tolist`` per column, then one dict per row."""
    return [
        {"position": p, "size": s, "yaw": y}
        for p, s, y in zip(rounded4(state.position[rows]).tolist(),
                           rounded4(state.size[rows]).tolist(),
                           round4(state.yaw[rows]), strict=True)
    ]


def _link(docs: list[dict[str, Any]], key: str, numbers: NDArray[np.int64]) -> None:
    for i in np.flatnonzero(numbers != NO_LINK).tolist():
        docs[i][key] = object_id(int(numbers[i]))


def _evidence_parts(site_id: str, from_id: str, to_id: str) -> tuple[str, str, str]:
    """The pieces of the changes' snapshot links (``app.services.evidence``): relative API
    paths, ``prefix + object id + suffix`` of the ``from`` or the ``to`` session."""
    return (f"/api/v1/sites/{site_id}/objects/", f"/snapshot?session={from_id}",
            f"/snapshot?session={to_id}")


def changes_doc(r: ChangeRows, site_id: str, from_id: str, to_id: str) -> list[dict[str, Any]]:
    """``[change_doc(c) for c in Diff(r).changes]``, straight from the index arrays: the
    per-change work is one dict (and its boxes) made from columns already converted.

    Each change also carries ``evidence``: links to the object's snapshot as of the
    ``from`` session (when it has a ``before`` box) and as of the ``to`` session (when it
    has an ``after`` box), else null. A link may answer 404: no RGB view of the object.
    """
    b, a = r.before, r.after
    pre, from_suffix, to_suffix = _evidence_parts(site_id, from_id, to_id)

    def ids(state: MapState, rows: NDArray[np.int64]) -> list[str]:
        return list(map(str, state.number[rows].tolist()))

    missing = [
        {"type": "missing", "object_id": o, "label": label, "before": box, "after": None,
         "probability": p, "evidence": {"before": pre + o + from_suffix, "after": None}}
        for o, label, box, p in zip(
            ids(b, r.missing), b.label[r.missing].tolist(), _box_docs(b, r.missing),
            round4(r.missing_probability), strict=True)
    ]
    _link(missing, "replaced_by", r.missing_replaced_by)
    unobserved = [
        {"type": "unobserved", "object_id": o, "label": label, "before": box, "after": None,
         "probability": p, "evidence": {"before": pre + o + from_suffix, "after": None}}
        for o, label, box, p in zip(
            ids(b, r.unobserved), b.label[r.unobserved].tolist(), _box_docs(b, r.unobserved),
            round4(r.unobserved_probability), strict=True)
    ]
    moved = [
        {"type": "moved", "object_id": o, "label": label, "before": box, "after": to,
         "probability": p, "distance": dist,
         "evidence": {"before": pre + o + from_suffix, "after": pre + o + to_suffix}}
        for o, label, box, to, p, dist in zip(
            ids(b, r.moved), b.label[r.moved].tolist(), _box_docs(b, r.moved),
            _box_docs(a, r.moved_to), round4(r.moved_probability),
            round4(r.moved_distance), strict=True)
    ]
    new = [
        {"type": "new", "object_id": o, "label": label, "before": None, "after": box,
         "probability": p, "evidence": {"before": None, "after": pre + o + to_suffix}}
        for o, label, box, p in zip(
            ids(a, r.new), a.label[r.new].tolist(), _box_docs(a, r.new),
            round4(r.new_probability), strict=True)
    ]
    _link(new, "replaces", r.new_replaces)
    return missing + unobserved + moved + new


def diff_wire_doc(site_id: str, before: SessionRecord, after: SessionRecord,
                  d: Diff) -> dict[str, Any]:
    """``diff_doc`` for an orjson response: ``changes`` is already JSON (``changes_json``),
    an ``orjson.Fragment`` that orjson writes as it is. Only orjson can serialise it."""
    return {
        "site": site_id,
        "from": session_ref(before),
        "to": session_ref(after),
        "changes": orjson.Fragment(changes_json(d.rows, site_id, before.id, after.id)),
        "counts": dict(d.counts),
    }


# The change objects of changes_json, key for key as orjson writes change_doc's dicts.
_BEFORE = b'"before":{"position":[%s],"size":[%s],"yaw":%s}'
_AFTER = b'"after":{"position":[%s],"size":[%s],"yaw":%s}'
_HEAD = b'{"type":"%s","object_id":"%s","label":%s,'
# ``@B@`` and ``@A@`` stand for the evidence links of the from and to sessions
# (``_templates``): each is the JSON string of one link with a ``%s`` for the object id
_EVIDENCE = b',"evidence":{"before":%s,"after":%s}'
_MISSING = (_HEAD % (b"missing", b"%s", b"%s") + _BEFORE + b',"after":null,"probability":%s'
            + _EVIDENCE % (b"@B@", b"null") + b"%s")
_UNOBSERVED = (_HEAD % (b"unobserved", b"%s", b"%s") + _BEFORE
               + b',"after":null,"probability":%s' + _EVIDENCE % (b"@B@", b"null") + b"}")
_MOVED = (_HEAD % (b"moved", b"%s", b"%s") + _BEFORE + b"," + _AFTER
          + b',"probability":%s,"distance":%s' + _EVIDENCE % (b"@B@", b"@A@") + b"}")
_NEW = (_HEAD % (b"new", b"%s", b"%s") + b'"before":null,' + _AFTER + b',"probability":%s'
        + _EVIDENCE % (b"null", b"@A@") + b"%s")


def _templates(site_id: str, from_id: str, to_id: str) -> tuple[bytes, bytes, bytes, bytes]:
    """The four change templates with this diff's evidence links in place."""
    pre, from_suffix, to_suffix = (
        orjson.dumps(part)[1:-1].replace(b"%", b"%%")
        for part in _evidence_parts(site_id, from_id, to_id))
    before = b'"' + pre + b"%s" + from_suffix + b'"'
    after = b'"' + pre + b"%s" + to_suffix + b'"'
    return tuple(t.replace(b"@B@", before).replace(b"@A@", after)  # type: ignore[return-value]
                 for t in (_MISSING, _UNOBSERVED, _MOVED, _NEW))


def _json_items(values: NDArray[Any] | list[float]) -> list[bytes]:
    """The JSON text of each value of a 1-D array or list, as orjson writes it anywhere in
    a document (numpy floats and Python floats alike, NaN and infinities as null)."""
    if not len(values):
        return []
    if isinstance(values, np.ndarray):
        values = np.ascontiguousarray(values)
    return orjson.dumps(values, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")


def _json_rows(values: NDArray[np.float64]) -> list[bytes]:
    """``b"x,y,z"`` of each row of an (N, 3) array: the inside of its JSON list."""
    if not len(values):
        return []
    text = orjson.dumps(np.ascontiguousarray(values), option=orjson.OPT_SERIALIZE_NUMPY)
    return text[2:-2].split(b"],[")


def _json_labels(labels: NDArray[np.str_]) -> list[bytes]:
    """Each label as a JSON string (each distinct label encoded once)."""
    names, codes = np.unique(labels, return_inverse=True)
    encoded = [orjson.dumps(name) for name in names.tolist()]
    return [encoded[c] for c in codes.tolist()]


def _json_boxes(state: MapState, rows: NDArray[np.int64]) -> tuple[list[bytes], ...]:
    """Position, size and yaw of each row to 0.1 mm / 1e-4 rad (``_box``): shorter
    documents, and the precision the map has."""
    return (_json_rows(rounded4(state.position[rows])), _json_rows(rounded4(state.size[rows])),
            _json_items(rounded4(state.yaw[rows])))


def _json_tails(key: bytes, numbers: NDArray[np.int64]) -> list[bytes]:
    """``}`` closing each change, with ``"key":"id"`` before it where a link is set."""
    tails = [b"}"] * len(numbers)
    for i in np.flatnonzero(numbers != NO_LINK).tolist():
        tails[i] = b',"%s":"%d"}' % (key, int(numbers[i]))
    return tails


def changes_json(r: ChangeRows, site_id: str, from_id: str, to_id: str) -> bytes:
    """``orjson.dumps(changes_doc(r, ...))``, byte for byte, without building the dicts.

    Every column is written by one ``orjson.dumps`` (numbers, boxes, probabilities) and
    split into its values; the change objects are then one bytes template per change type,
    filled row by row. No per-change container is made, so a far-apart diff costs little
    more than its JSON and leaves nothing to the garbage collector.
    """
    b, a = r.before, r.after
    missing_t, unobserved_t, moved_t, new_t = _templates(site_id, from_id, to_id)
    out: list[bytes] = []
    ids = _json_items(b.number[r.missing])
    out += map(missing_t.__mod__, zip(
        ids, _json_labels(b.label[r.missing]),
        *_json_boxes(b, r.missing), _json_items(round4(r.missing_probability)), ids,
        _json_tails(b"replaced_by", r.missing_replaced_by), strict=True))
    ids = _json_items(b.number[r.unobserved])
    out += map(unobserved_t.__mod__, zip(
        ids, _json_labels(b.label[r.unobserved]),
        *_json_boxes(b, r.unobserved), _json_items(round4(r.unobserved_probability)), ids,
        strict=True))
    ids = _json_items(b.number[r.moved])
    out += map(moved_t.__mod__, zip(
        ids, _json_labels(b.label[r.moved]),
        *_json_boxes(b, r.moved), *_json_boxes(a, r.moved_to),
        _json_items(round4(r.moved_probability)), _json_items(round4(r.moved_distance)),
        ids, ids, strict=True))
    ids = _json_items(a.number[r.new])
    out += map(new_t.__mod__, zip(
        ids, _json_labels(a.label[r.new]),
        *_json_boxes(a, r.new), _json_items(round4(r.new_probability)), ids,
        _json_tails(b"replaces", r.new_replaces), strict=True))
    return b"[" + b",".join(out) + b"]"


def objects_doc(state: MapState) -> list[dict[str, Any]]:
    """The contract's object list, built column-wise (5 000 objects in a few ms)."""
    numbers = state.number.tolist()
    labels = state.label.tolist()
    pos = np.round(state.position, 4).tolist()
    size = np.round(state.size, 4).tolist()
    yaw = np.round(state.yaw, 4).tolist()
    prob = np.round(state.probability, 4).tolist()
    states = [STATE_NAMES[s] for s in state.state.tolist()]
    present = state.present.tolist()
    return [
        {
            "id": str(numbers[i]), "label": labels[i], "position": pos[i], "size": size[i],
            "yaw": yaw[i], "probability": prob[i], "state": states[i], "present": present[i],
        }
        for i in range(len(numbers))
    ]


def alarm_doc(alarm: Alarm, reference: SessionRecord | None,
              answer_session: SessionRecord | None) -> dict[str, Any]:
    return {
        "id": alarm.id,
        "status": alarm.status,
        "fired_at": rfc3339(alarm.fired_at),
        "source": alarm.source,
        "kind": alarm.kind,
        "details": alarm.details,
        "reference_session": session_ref(reference) if reference else None,
        "answer_session": session_ref(answer_session) if answer_session else None,
        "answered_at": rfc3339(alarm.answered_at),
        "answer": alarm.answer,
    }
