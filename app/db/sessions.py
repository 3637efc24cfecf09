"""The session log: sessions with their frames and detections, written in bulk."""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import Connection, Table, select, update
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
    connection = db.connection()
    if arrays.n_frames:
        pos, quat = arrays.frame_position.T.tolist(), arrays.frame_orientation.T.tolist()
        _executemany(connection, FrameRecord.__table__, {
            "session_id": [session_id] * arrays.n_frames,
            "idx": list(range(arrays.n_frames)),
            "t": arrays.frame_t.tolist(),
            "camera": [arrays.camera_names[c] for c in arrays.frame_camera.tolist()],
            "px": pos[0], "py": pos[1], "pz": pos[2],
            "qx": quat[0], "qy": quat[1], "qz": quat[2], "qw": quat[3],
            "rgb": list(arrays.frame_rgb), "depth": list(arrays.frame_depth),
            "detected": arrays.frame_detected.tolist(),
        })
    if arrays.n_detections:
        _executemany(connection, DetectionRecord.__table__, detection_columns(session_id, arrays))
    return record


def detection_columns(session_id: str, arrays: SessionArrays) -> dict[str, list[Any]]:
    """The ``detections`` rows of a session, column by column."""
    n = arrays.n_detections
    bbox, center, size = arrays.det_bbox.T, arrays.det_center.T, arrays.det_size.T
    return {
        "session_id": [session_id] * n,
        "idx": list(range(n)),
        "frame_idx": arrays.det_frame.tolist(),
        "label": list(arrays.det_label),
        "raw_label": list(arrays.det_raw_label),
        "confidence": arrays.det_confidence.tolist(),
        "u_min": _nullable(bbox[0]), "v_min": _nullable(bbox[1]),
        "u_max": _nullable(bbox[2]), "v_max": _nullable(bbox[3]),
        "cx": _nullable(center[0]), "cy": _nullable(center[1]), "cz": _nullable(center[2]),
        "sx": _nullable(size[0]), "sy": _nullable(size[1]), "sz": _nullable(size[2]),
        "yaw": _nullable(arrays.det_yaw),
    }


def detection_rows(session_id: str, arrays: SessionArrays) -> list[dict[str, Any]]:
    """The same rows as dicts (for comparisons with the ORM and Core insert paths)."""
    columns = detection_columns(session_id, arrays)
    return [dict(zip(columns, row, strict=True)) for row in zip(*columns.values(), strict=True)]


def _nullable(values: np.ndarray) -> list[float | None]:
    """A float column with NaN as SQL NULL."""
    out: list[float | None] = values.tolist()
    if np.isnan(values).any():
        out = [None if v != v else v for v in out]
    return out


def _executemany(connection: Connection, table: Table, columns: dict[str, list[Any]]) -> None:
    """One executemany of positional rows through Core's driver-level API: no per-row dict
    or ORM bookkeeping (the ORM bulk path was 4x slower for 50 000 detections)."""
    names = list(columns)
    marker = "?" if connection.dialect.paramstyle == "qmark" else "%s"
    sql = (f"INSERT INTO {table.name} ({', '.join(names)}) "
           f"VALUES ({', '.join([marker] * len(names))})")
    connection.exec_driver_sql(sql, list(zip(*columns.values(), strict=True)))


def frame_positions(db: Session, session_id: str) -> np.ndarray:
    """(F, 3) camera positions of a session's frames in time order (its path)."""
    rows = db.execute(select(FrameRecord.px, FrameRecord.py, FrameRecord.pz)
                      .where(FrameRecord.session_id == session_id)
                      .order_by(FrameRecord.idx)).all()
    return np.array(rows, dtype=np.float64).reshape(len(rows), 3)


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
            DetectionRecord.partial, DetectionRecord.lifted,
        )
        .where(DetectionRecord.session_id == record.id)
        .order_by(DetectionRecord.idx)
    ).all()
    f = np.array([(r[0], r[2], r[3], r[4], r[5], r[6], r[7], r[8]) for r in frames],
                 dtype=np.float64).reshape(-1, 8)
    d = np.array([r[3:15] for r in dets], dtype=np.float64).reshape(-1, 12)
    partial = np.array([bool(r[15]) for r in dets], dtype=np.bool_)
    lifted = np.array([bool(r[16]) for r in dets], dtype=np.bool_)
    # a session with lifted boxes has the columns, even where none of them is partial
    has_lifted = bool(lifted.any())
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
        det_partial=partial if has_lifted or partial.any() else None,
        det_lifted=lifted if has_lifted or partial.any() else None,
    )
