"""The session log: sessions with their frames and detections, written in bulk."""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from app.db.models import DetectionRecord, FrameRecord, SessionRecord
from app.domain.observations import Camera
from app.session_arrays import SessionArrays


def get(db: Session, site_id: str, session_id: str) -> SessionRecord | None:
    record = db.get(SessionRecord, session_id)
    return record if record is not None and record.site_id == site_id else None


def by_idempotency_key(db: Session, site_id: str, key: str) -> SessionRecord | None:
    return db.scalar(
        select(SessionRecord).where(
            SessionRecord.site_id == site_id, SessionRecord.idempotency_key == key
        )
    )


def by_content(db: Session, site_id: str, sha256: str) -> SessionRecord | None:
    return db.scalar(
        select(SessionRecord).where(
            SessionRecord.site_id == site_id, SessionRecord.content_sha256 == sha256
        )
    )


def in_time_order(db: Session, site_id: str, statuses: tuple[str, ...] | None = None) -> list[
    SessionRecord
]:
    """The site's sessions by ``started_at`` (ties by id), the order the map applies them."""
    query = select(SessionRecord).where(SessionRecord.site_id == site_id)
    if statuses is not None:
        query = query.where(SessionRecord.status.in_(statuses))
    return list(db.scalars(query.order_by(SessionRecord.started_at, SessionRecord.id)))


def set_status(db: Session, session_ids: list[str], status: str, error: str | None = None) -> None:
    if session_ids:
        db.execute(
            update(SessionRecord)
            .where(SessionRecord.id.in_(session_ids))
            .values(status=status, error=error)
        )


def add(
    db: Session,
    *,
    session_id: str,
    site_id: str,
    name: str,
    robot: str,
    started_at: datetime,
    ended_at: datetime,
    uploaded_at: datetime,
    idempotency_key: str | None,
    content_sha256: str,
    source: str,
    arrays: SessionArrays,
) -> SessionRecord:
    """Insert a session and all its rows through Core executemany (no ORM objects per row)."""
    cameras = {
        name: camera.__dict__ for name, camera in zip(arrays.camera_names, arrays.cameras,
                                                       strict=True)
    }
    record = SessionRecord(
        id=session_id,
        site_id=site_id,
        name=name,
        robot=robot,
        started_at=started_at,
        ended_at=ended_at,
        uploaded_at=uploaded_at,
        status="queued",
        error=None,
        idempotency_key=idempotency_key,
        content_sha256=content_sha256,
        source=source,
        cameras=cameras,
        n_frames=arrays.n_frames,
        n_detections=arrays.n_detections,
    )
    db.add(record)
    db.flush()
    if arrays.n_frames:
        pos, quat = arrays.frame_position.tolist(), arrays.frame_orientation.tolist()
        cam_names = [arrays.camera_names[c] for c in arrays.frame_camera.tolist()]
        detected = arrays.frame_detected.tolist()
        db.execute(
            insert(FrameRecord),
            [
                {
                    "session_id": session_id, "idx": i, "t": t, "camera": cam_names[i],
                    "px": p[0], "py": p[1], "pz": p[2],
                    "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3],
                    "rgb": arrays.frame_rgb[i], "depth": arrays.frame_depth[i],
                    "detected": detected[i],
                }
                for i, (t, p, q) in enumerate(zip(arrays.frame_t.tolist(), pos, quat, strict=True))
            ],
        )
    if arrays.n_detections:
        db.execute(insert(DetectionRecord), list(_detection_rows(session_id, arrays)))
    return record


def _none_if_nan(values: list[float]) -> list[float | None]:
    return [None if v != v else v for v in values]


def _detection_rows(session_id: str, a: SessionArrays) -> Any:
    frame = a.det_frame.tolist()
    conf = a.det_confidence.tolist()
    bbox = a.det_bbox.tolist()
    center = a.det_center.tolist()
    size = a.det_size.tolist()
    yaw = a.det_yaw.tolist()
    has_bbox = (~np.isnan(a.det_bbox[:, 0])).tolist()
    has_box = (~np.isnan(a.det_center[:, 0])).tolist()
    for i in range(a.n_detections):
        b = bbox[i] if has_bbox[i] else (None, None, None, None)
        c = center[i] if has_box[i] else (None, None, None)
        s = size[i] if has_box[i] else (None, None, None)
        yield {
            "session_id": session_id, "idx": i, "frame_idx": frame[i],
            "label": a.det_label[i], "raw_label": a.det_raw_label[i], "confidence": conf[i],
            "u_min": b[0], "v_min": b[1], "u_max": b[2], "v_max": b[3],
            "cx": c[0], "cy": c[1], "cz": c[2], "sx": s[0], "sy": s[1], "sz": s[2],
            "yaw": yaw[i] if has_box[i] else None,
        }


def load_arrays(db: Session, record: SessionRecord) -> SessionArrays:
    """The stored session back as columns, for the worker."""
    names = tuple(record.cameras)
    cameras = tuple(Camera(**record.cameras[n]) for n in names)
    index = {n: i for i, n in enumerate(names)}
    frames = db.execute(
        select(
            FrameRecord.t, FrameRecord.camera, FrameRecord.px, FrameRecord.py, FrameRecord.pz,
            FrameRecord.qx, FrameRecord.qy, FrameRecord.qz, FrameRecord.qw,
            FrameRecord.rgb, FrameRecord.depth, FrameRecord.detected,
        )
        .where(FrameRecord.session_id == record.id)
        .order_by(FrameRecord.idx)
    ).all()
    dets = db.execute(
        select(
            DetectionRecord.frame_idx, DetectionRecord.label, DetectionRecord.raw_label,
            DetectionRecord.confidence,
            DetectionRecord.u_min, DetectionRecord.v_min, DetectionRecord.u_max,
            DetectionRecord.v_max,
            DetectionRecord.cx, DetectionRecord.cy, DetectionRecord.cz,
            DetectionRecord.sx, DetectionRecord.sy, DetectionRecord.sz, DetectionRecord.yaw,
        )
        .where(DetectionRecord.session_id == record.id)
        .order_by(DetectionRecord.idx)
    ).all()
    f = np.array([(r[0], r[2], r[3], r[4], r[5], r[6], r[7], r[8]) for r in frames],
                 dtype=np.float64).reshape(-1, 8)
    d = np.array([r[3:] for r in dets], dtype=np.float64).reshape(-1, 12)
    return SessionArrays(
        camera_names=names,
        cameras=cameras,
        frame_t=f[:, 0].copy(),
        frame_camera=np.array([index[r[1]] for r in frames], dtype=np.int64),
        frame_position=f[:, 1:4].copy(),
        frame_orientation=f[:, 4:8].copy(),
        frame_rgb=tuple(r[9] for r in frames),
        frame_depth=tuple(r[10] for r in frames),
        frame_detected=np.array([bool(r[11]) for r in frames], dtype=bool),
        det_frame=np.array([r[0] for r in dets], dtype=np.int64),
        det_label=tuple(r[1] for r in dets),
        det_raw_label=tuple(r[2] for r in dets),
        det_confidence=d[:, 0].copy(),
        det_bbox=d[:, 1:5].copy(),
        det_center=d[:, 5:8].copy(),
        det_size=d[:, 8:11].copy(),
        det_yaw=d[:, 11].copy(),
    )
