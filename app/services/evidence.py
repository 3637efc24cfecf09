"""Evidence: each object's best observation per session, and its snapshot (issue 3 item 4).

For every processed session the worker keeps, per object that the session's detections
were attributed to (``detection_objects``), one observation: the detection with a 2D box
in a frame that names an RGB file if there is one, else any; among those the most
confident (ties: the earliest detection). It is derived data, stored with the session's
results (``object_evidence``) and rewritten with them on a replay.

``GET /api/v1/sites/{site}/objects/{id}/snapshot[?session=]`` serves a JPEG crop of the
observation of the most recent session (up to ``session``, default the latest) that saw
the object in an RGB frame whose file is still stored: a session whose frames were
deleted by retention falls back to an earlier one, and with none left the answer is 404.
Recency comes first so that a diff's ``after`` link shows the object as the ``to``
session saw it; within a session the best observation is kept.

Diff documents link to snapshots with relative API paths (``snapshot_path``): they do
not depend on ``OBJMAP_PUBLIC_URL``; events, read outside the API, carry absolute links.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image
from sqlalchemy import and_, bindparam, delete, insert, select
from sqlalchemy.orm import Session

from app.db.models import FrameRecord, ObjectEvidence, SessionFile, SessionResult
from app.session_arrays import SessionArrays

MARGIN = 0.15
"""Margin around the box, as a fraction of its larger side (at least ``MIN_MARGIN_PX``)."""
MIN_MARGIN_PX = 8
MAX_SIDE = 512
"""A crop larger than this on either side is scaled down to it."""
JPEG_QUALITY = 85


@dataclass(frozen=True)
class SessionEvidence:
    """Per object (``number``) of one session: the chosen detection's frame, box,
    confidence, and whether a snapshot can be cut from it (``rgb``)."""

    number: np.ndarray
    frame: np.ndarray
    confidence: np.ndarray
    bbox: np.ndarray
    rgb: np.ndarray

    def rows(self, site_id: str, session_id: str, seq: int) -> list[dict[str, Any]]:
        bbox = self.bbox.tolist()
        return [
            {"session_id": session_id, "object_number": n, "site_id": site_id, "seq": seq,
             "frame_idx": f, "confidence": c,
             "u_min": _num(b[0]), "v_min": _num(b[1]), "u_max": _num(b[2]), "v_max": _num(b[3]),
             "rgb": r}
            for n, f, c, b, r in zip(self.number.tolist(), self.frame.tolist(),
                                     self.confidence.tolist(), bbox, self.rgb.tolist(),
                                     strict=True)
        ]


def _num(value: float) -> float | None:
    return None if value != value else float(value)  # NaN → None


def of_session(arrays: SessionArrays, detection_objects: np.ndarray) -> SessionEvidence:
    """The best observation of each object the session's detections were attributed to,
    column-wise: sort by (object, has RGB box, confidence) and keep each object's last."""
    numbers = np.asarray(detection_objects, dtype=np.int64)
    rows = np.flatnonzero(numbers > 0)
    has_rgb = np.array([p is not None for p in arrays.frame_rgb], dtype=bool)
    frame = arrays.det_frame[rows]
    rgb = ~np.isnan(arrays.det_bbox[rows, 0]) & (has_rgb[frame] if has_rgb.size else False)
    conf = arrays.det_confidence[rows]
    # lexsort: the last key is the primary one; -rows makes the earliest detection win ties
    order = np.lexsort((-rows, conf, rgb, numbers[rows]))
    sorted_numbers = numbers[rows][order]
    last = np.flatnonzero(np.r_[sorted_numbers[1:] != sorted_numbers[:-1], True]) \
        if sorted_numbers.size else np.zeros(0, np.int64)
    pick = rows[order][last]
    return SessionEvidence(
        number=numbers[pick], frame=arrays.det_frame[pick],
        confidence=arrays.det_confidence[pick], bbox=arrays.det_bbox[pick].reshape(-1, 4),
        rgb=rgb[order][last],
    )


def store(db: Session, site_id: str, session_id: str, seq: int,
          evidence: SessionEvidence) -> None:
    rows = evidence.rows(site_id, session_id, seq)
    if rows:
        db.execute(insert(ObjectEvidence.__table__), rows)


def delete_sessions(db: Session, session_ids: list[str]) -> None:
    if session_ids:
        db.execute(delete(ObjectEvidence).where(ObjectEvidence.session_id.in_(session_ids)))


@dataclass(frozen=True)
class Found:
    """The observation a snapshot is cut from, and the blob of its RGB frame."""

    session_id: str
    frame_idx: int
    bbox: tuple[float, float, float, float]
    confidence: float
    sha256: str


# the most recent session (up to a seq) with an RGB observation whose file is still stored
_BEST = (
    select(ObjectEvidence.session_id, ObjectEvidence.frame_idx, ObjectEvidence.u_min,
           ObjectEvidence.v_min, ObjectEvidence.u_max, ObjectEvidence.v_max,
           ObjectEvidence.confidence, SessionFile.sha256)
    .join(FrameRecord, and_(FrameRecord.session_id == ObjectEvidence.session_id,
                            FrameRecord.idx == ObjectEvidence.frame_idx))
    .join(SessionFile, and_(SessionFile.session_id == ObjectEvidence.session_id,
                            SessionFile.path == FrameRecord.rgb))
    .where(ObjectEvidence.site_id == bindparam("site_id"),
           ObjectEvidence.object_number == bindparam("number"),
           ObjectEvidence.rgb.is_(True), ObjectEvidence.seq <= bindparam("seq"))
    .order_by(ObjectEvidence.seq.desc())
    .limit(1)
)


def session_seq(db: Session, site_id: str, session_id: str) -> int | None:
    """The processed session's place in the site's applied order (None: not processed)."""
    return db.scalar(select(SessionResult.seq).where(
        SessionResult.site_id == site_id, SessionResult.session_id == session_id))


def best(db: Session, site_id: str, number: int, up_to_seq: int | None = None) -> Found | None:
    seq = up_to_seq if up_to_seq is not None else 2**31 - 1
    row = db.execute(_BEST, {"site_id": site_id, "number": number, "seq": seq}).first()
    if row is None:
        return None
    sid, frame, u0, v0, u1, v1, conf, sha = row
    return Found(sid, int(frame), (float(u0), float(v0), float(u1), float(v1)), float(conf),
                 str(sha))


def crop_box(bbox: tuple[float, float, float, float], width: int,
             height: int) -> tuple[int, int, int, int]:
    """The box with its margin, in whole pixels, inside the image (at least 1 × 1)."""
    u0, v0, u1, v1 = bbox
    margin = max(MARGIN * max(u1 - u0, v1 - v0), MIN_MARGIN_PX)
    left = int(np.clip(np.floor(u0 - margin), 0, width - 1))
    top = int(np.clip(np.floor(v0 - margin), 0, height - 1))
    right = int(np.clip(np.ceil(u1 + margin), left + 1, width))
    bottom = int(np.clip(np.ceil(v1 + margin), top + 1, height))
    return left, top, right, bottom


def crop_jpeg(image_bytes: bytes, bbox: tuple[float, float, float, float]) -> bytes:
    """A JPEG of the box and its margin, at most ``MAX_SIDE`` pixels on a side."""
    with Image.open(io.BytesIO(image_bytes)) as image:
        image.draft("RGB", image.size)
        rgb = image.convert("RGB")
    crop = rgb.crop(crop_box(bbox, rgb.width, rgb.height))
    crop.thumbnail((MAX_SIDE, MAX_SIDE))
    out = io.BytesIO()
    crop.save(out, format="JPEG", quality=JPEG_QUALITY)
    return out.getvalue()


def snapshot_path(site_id: str, object_id: str, session_id: str | None = None) -> str:
    path = f"/api/v1/sites/{site_id}/objects/{object_id}/snapshot"
    return path if session_id is None else f"{path}?session={session_id}"
