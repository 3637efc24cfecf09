"""Geometric sightings (``ObjectSighting``): per session, the objects the geometric step
saw (or looked for and did not see: ``absent``) and the views they added to their
appearance models (app.domain.appearance). The JSON ``box`` holds the cluster's box and,
for a change's cluster, a sample of its points (``sample``, [[x, y, z], ...] in metres to
the millimetre, at most ``clustering.MAX_SAMPLE``), served in the object's history."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from sqlalchemy import delete, insert, select
from sqlalchemy.orm import Session

from app.db.models import ObjectSighting
from app.domain.appearance import MAX_VIEWS, AppearanceModels, Sighting, count_absent


def replace(db: Session, site_id: str, session_id: str, seq: int,
            sightings: Iterable[Sighting]) -> None:
    """The session's sightings, instead of any stored before (a replay rewrites them)."""
    db.execute(delete(ObjectSighting).where(ObjectSighting.session_id == session_id))
    rows = [{
        "session_id": session_id, "object_number": s.number, "site_id": site_id, "seq": seq,
        "kind": s.kind, "box": _box(s), "points": s.points, "view_count": len(s.views),
        "views": np.stack(s.views).astype("<f4").tobytes() if s.views else None,
    } for s in sightings]
    if rows:
        db.execute(insert(ObjectSighting), rows)


def _box(s: Sighting) -> dict[str, Any]:
    """The ``box`` column: the box to 0.1 mm, and the sample of points, if any, to 1 mm
    (``point_sample`` rounded it so: stored, it reads back to the bit)."""
    box: dict[str, Any] = {"position": [round(float(v), 4) for v in s.center],
                           "size": [round(float(v), 4) for v in s.size],
                           "yaw": round(s.yaw, 4)}
    if s.sample is not None:
        box["sample"] = [[round(float(v), 3) for v in p] for p in s.sample]
    return box


def models(db: Session, seqs: dict[str, int]) -> AppearanceModels:
    """The appearance models after the sessions ``seqs`` (id → place in the order): one
    pass over their sightings, in session order (``AppearanceModels.with_sightings``)."""
    if not seqs:
        return AppearanceModels()
    found = db.execute(
        select(ObjectSighting.session_id, ObjectSighting.object_number, ObjectSighting.kind,
               ObjectSighting.view_count, ObjectSighting.views)
        .where(ObjectSighting.session_id.in_(list(seqs))))
    rows = sorted(((seqs[sid], int(number), kind, count, views)
                   for sid, number, kind, count, views in found), key=lambda r: r[:2])
    views: dict[int, list[np.ndarray]] = {}
    absent: dict[int, int] = {}
    for _, number, kind, count, blob in rows:
        count_absent(absent, number, kind)
        if blob and count:
            views.setdefault(number, []).extend(
                np.frombuffer(blob, "<f4").astype(np.float64).reshape(count, -1))
    return AppearanceModels(
        {n: np.stack(v[-MAX_VIEWS:]) for n, v in views.items()}, absent)


def of_object(db: Session, site_id: str, number: int) -> list[ObjectSighting]:
    """One object's sightings, in session order."""
    return list(db.scalars(
        select(ObjectSighting)
        .where(ObjectSighting.site_id == site_id, ObjectSighting.object_number == number)
        .order_by(ObjectSighting.seq)))
