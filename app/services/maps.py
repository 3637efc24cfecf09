"""Reading the map: objects, one object's history, movability history, the pose graph."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import numpy as np
import orjson
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import results, sessions, sightings, sites
from app.db.models import DetectionRecord, FrameRecord, ObjectStateRecord
from app.domain.geometric_objects import is_listed
from app.domain.map_state import MapState
from app.errors import not_found
from app.services.documents import objects_doc, parse_object_id, session_ref


def objects(db: Session, site_id: str, *, present: bool | None = None,
            label: str | None = None) -> list[dict[str, Any]]:
    """The contract's object list after the latest finished session."""
    return _objects_after(db, results.latest_session_id(db, site_id), present, label)


def _objects_after(db: Session, latest: str | None, present: bool | None,
                   label: str | None) -> list[dict[str, Any]]:
    state = results.snapshot(db, latest) if latest else None
    if state is None:
        return []
    # latent geometry is not an object yet (app.domain.geometric_objects), and an object
    # merged into another (a move found late, app.domain.map_update) is that one now
    mask = is_listed(state)
    if present is not None:
        mask &= state.present == present
    if label is not None:
        mask &= state.label == label
    return objects_doc(state if mask.all() else state.select(mask))


_rendered: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
_rendered_lock = threading.Lock()


def objects_json(db: Session, site_id: str, *, present: bool | None = None,
                 label: str | None = None) -> bytes:
    """``objects`` rendered as JSON, cached per map version (a stored map never changes
    until its session is replayed, which gives it a new version)."""
    latest = results.latest_session_id(db, site_id)
    stamp = results.version(db, latest) if latest else None
    key = (site_id, latest, stamp, present, label)
    with _rendered_lock:
        cached = _rendered.get(key)
        if cached is not None:
            _rendered.move_to_end(key)
            return cached
    body = orjson.dumps(_objects_after(db, latest, present, label))
    with _rendered_lock:
        _rendered[key] = body
        while len(_rendered) > 16:
            _rendered.popitem(last=False)
    return body


def object_detail(db: Session, site_id: str, object_id: str) -> dict[str, Any] | None:
    """The object now, and its state, probability and place after every session since it
    was first mapped (``unknown`` sessions carry the previous values over). A session in
    which the object was not seen but an object later merged into it was (a move found a
    session late, ``map_update`` step 7) shows that sighting, ``merged_from`` that row:
    the object was at its new place then, and the move is shown there, once."""
    number = parse_object_id(object_id)
    if number is None or results.object_record(db, site_id, number) is None:
        return None
    latest = results.latest_session_id(db, site_id)
    state = results.snapshot(db, latest) if latest else None
    if state is None:
        return None
    row = int(np.searchsorted(state.number, number))
    if row >= len(state) or state.number[row] != number:
        return None
    doc = objects_doc(state.select(np.array([row])))[0]
    if state.merged_into[row]:
        doc["merged_into"] = str(int(state.merged_into[row]))
    site = sites.get(db, site_id)
    threshold = site.move_threshold if site is not None else 0.3
    by_session = dict(results.object_history(db, site_id, number))
    young_sightings = _merged_sightings(db, site_id, state, number)
    seen_by_geometry = {g.session_id: g for g in sightings.of_object(db, site_id, number)}
    history: list[dict[str, Any]] = []
    last: dict[str, Any] | None = None
    moved_in: set[int] = set()
    for record in sessions.in_time_order(db, site_id, ("processed",)):
        rec = by_session.get(record.id)
        merged_from = None
        if record.id in young_sightings and (rec is None or rec.state != "active"):
            merged_from, rec = young_sightings[record.id]
        if rec is not None:
            before = last
            last = {
                "probability": round(rec.probability, 4),
                "position": [round(rec.x, 4), round(rec.y, 4), round(rec.z, 4)],
                "size": [round(rec.sx, 4), round(rec.sy, 4), round(rec.sz, 4)],
                "yaw": round(rec.yaw, 4), "present": rec.present,
            }
            history.append({"session": session_ref(record), "state": rec.state, **last,
                            "moved": rec.moved, "detections": rec.hits,
                            "expected_frames": rec.expected})
            if merged_from is not None:  # its first sighting there is the move
                history[-1]["moved"] = rec.moved or merged_from not in moved_in
                history[-1]["merged_from"] = str(merged_from)
                moved_in.add(merged_from)
            elif (rec.moved and moved_in and before is not None
                  and _near(before, last, threshold)):
                history[-1]["moved"] = False  # the merge itself: shown where it moved
            seen = seen_by_geometry.get(record.id)
            if seen is not None:  # the geometric step's cluster (issue 4 item 5)
                history[-1]["geometry"] = {"kind": seen.kind, **seen.box,
                                           "points": seen.points}
        elif last is not None:
            history.append({"session": session_ref(record), "state": "unknown", **last,
                            "moved": False, "detections": 0, "expected_frames": 0})
    doc["history"] = history
    return doc


def _near(a: dict[str, Any], b: dict[str, Any], radius: float) -> bool:
    """Whether two history entries put the object within ``radius`` metres."""
    return float(np.linalg.norm(np.subtract(a["position"], b["position"]))) <= radius


def _merged_sightings(db: Session, site_id: str, state: MapState,
                      number: int) -> dict[str, tuple[int, ObjectStateRecord]]:
    """Per session id, a sighting (active) of a row merged into object ``number``."""
    out: dict[str, tuple[int, ObjectStateRecord]] = {}
    for young in state.number[state.merged_into == number].tolist():
        for session_id, rec in results.object_history(db, site_id, int(young)):
            if rec.state == "active":
                out.setdefault(session_id, (int(young), rec))
    return out


def movability_history(db: Session, site_id: str) -> list[dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for session, m in results.movability_history(db, site_id):
        entry = out.setdefault(session.id, {"session": session_ref(session), "classes": []})
        entry["classes"].append({"label": m.label, "movability": round(m.movability, 4),
                                 "objects": m.objects})
    return list(out.values())


def pose_graph(db: Session, site_id: str, session_id: str | None) -> dict[str, Any]:
    """Poses (camera frames), objects, pose–pose edges (consecutive poses of a session) and
    pose–object edges (a pose whose detection was attributed to the object)."""
    chosen = sessions.in_time_order(db, site_id, ("processed",))
    if session_id is not None:
        chosen = [s for s in chosen if s.id == session_id]
        if not chosen:
            raise not_found(f"finished session {session_id!r}")
    poses: list[dict[str, Any]] = []
    pose_pose: list[list[int]] = []
    pose_object: list[dict[str, Any]] = []
    for record in chosen:
        base = len(poses)
        frames = db.execute(
            select(FrameRecord.idx, FrameRecord.t, FrameRecord.px, FrameRecord.py,
                   FrameRecord.pz, FrameRecord.qx, FrameRecord.qy, FrameRecord.qz,
                   FrameRecord.qw)
            .where(FrameRecord.session_id == record.id).order_by(FrameRecord.idx)
        ).all()
        for f in frames:
            poses.append({"id": base + f[0], "session_id": record.id, "frame": f[0], "t": f[1],
                          "position": [f[2], f[3], f[4]],
                          "orientation": [f[5], f[6], f[7], f[8]]})
        pose_pose.extend([base + i, base + i + 1] for i in range(len(frames) - 1))
        attributed = results.detection_objects(db, record.id)
        if attributed is None or attributed.size == 0:
            continue
        det_frames = np.array(db.scalars(
            select(DetectionRecord.frame_idx).where(DetectionRecord.session_id == record.id)
            .order_by(DetectionRecord.idx)
        ).all(), dtype=np.int64)
        pairs = {(int(fr), int(ob)) for fr, ob in zip(det_frames, attributed, strict=True)
                 if ob > 0}
        pose_object.extend({"pose": base + fr, "object_id": str(ob)} for fr, ob in sorted(pairs))
    return {"site": site_id, "poses": poses, "objects": objects(db, site_id),
            "pose_pose_edges": pose_pose, "pose_object_edges": pose_object}

