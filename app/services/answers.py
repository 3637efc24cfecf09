"""What an alarm answer adds to the diff document: the changes ranked by surprise
(``app.domain.surprise``), each place named by a landmark (``app.domain.landmarks``), the
objects the patrol did not check, and a short text for a phone notification.

Everything is added to the contract's diff document; nothing is removed from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy.orm import Session

from app.db import results
from app.db.models import SessionRecord
from app.domain import landmarks
from app.domain.map_state import MapState
from app.domain.surprise import ranking, surprise

MAX_NAMED = 5
"""Objects named per kind of change in the summary; the rest are counted."""
MAX_UNCHECKED = 20
"""Entries of the answer's ``unobserved`` list (all of them are also ``changes``): it
keeps the answer, and the event that carries it, small."""


@dataclass(frozen=True)
class Belief:
    """What the map believed before the changes: the map after the ``from`` session and the
    class movability stored with it (seed 003 eq. 6)."""

    before: MapState
    movability: dict[str, float]

    @classmethod
    def empty(cls) -> Belief:
        return cls(MapState.empty(), {})


def belief(db: Session, reference: SessionRecord | None,
           before: MapState | None = None) -> Belief:
    """The belief after ``reference`` (its stored map unless ``before`` is given)."""
    if reference is None:
        return Belief.empty()
    state = before if before is not None else results.snapshot(db, reference.id)
    movability = {m.label: m.movability for m in results.latest_movability(db, reference.id)}
    return Belief(state if state is not None else MapState.empty(), movability)


def _place(change: dict[str, Any]) -> list[float]:
    box = change.get("before") or change.get("after") or {}
    return list(box.get("position") or [np.nan, np.nan, np.nan])


def score(changes: list[dict[str, Any]], belief: Belief) -> np.ndarray:
    """Surprise in bits of each change document (NaN for ``unobserved``)."""
    before = belief.before
    numbers = np.array([int(c["object_id"]) for c in changes], dtype=np.int64)
    rows = np.searchsorted(before.number, numbers)
    rows = np.clip(rows, 0, max(len(before) - 1, 0))
    known = (before.number[rows] == numbers) if len(before) else np.zeros(len(changes), bool)
    p = np.where(known, before.probability[rows] if len(before) else 0.0, 0.0)
    m = np.array([belief.movability.get(c["label"], np.nan) for c in changes], dtype=float)
    d = np.array([c.get("distance") or 0.0 for c in changes], dtype=float)
    return surprise([c["type"] for c in changes], p, m, d)


def _near(changes: list[dict[str, Any]], before: MapState) -> list[str | None]:
    marks = landmarks.landmark_rows(before.probability, before.size, before.present)
    if not changes or marks.size == 0:
        return [None] * len(changes)
    found = landmarks.nearest(
        np.array([_place(c) for c in changes], dtype=float),
        np.array([c["label"] for c in changes]),
        before.position[marks], before.label[marks],
    )
    names = before.label[marks].tolist()
    return [names[i] if i >= 0 else None for i in found.tolist()]


def ranked(changes: list[dict[str, Any]], belief: Belief) -> list[dict[str, Any]]:
    """Copies of the change documents with ``surprise`` (bits, None for ``unobserved``)
    and ``near`` (a landmark's label, or None), most surprising first."""
    if not changes:
        return []
    s = score(changes, belief)
    near = _near(changes, belief.before)
    out = []
    for i in ranking(s).tolist():
        value = float(s[i])
        out.append({**changes[i], "surprise": None if np.isnan(value) else round(value, 3),
                    "near": near[i]})
    return out


def rank_answer(doc: dict[str, Any], belief: Belief) -> dict[str, Any]:
    """The diff document as an alarm answer: ``changes`` ranked (unobserved last), and
    ``unobserved`` listing what the patrol did not check, surest first (at most
    ``MAX_UNCHECKED``; ``unobserved_total`` counts them all)."""
    doc["changes"] = ranked(doc["changes"], belief)
    unchecked = [c for c in doc["changes"] if c["type"] == "unobserved"]
    unchecked.sort(key=lambda c: -float(c.get("probability") or 0.0))
    doc["unobserved"] = [
        {"object_id": c["object_id"], "label": c["label"], "position": _place(c),
         "probability": c["probability"], "near": c["near"],
         "evidence": (c.get("evidence") or {}).get("before")}
        for c in unchecked[:MAX_UNCHECKED]
    ]
    doc["unobserved_total"] = len(unchecked)
    return doc


# ---------------------------------------------------------------- the summary


def _parse(value: str | None) -> datetime | None:
    return None if value is None else datetime.fromisoformat(value.replace("Z", "+00:00"))


def local_time(when: datetime, zone: ZoneInfo, today: datetime | None = None) -> str:
    """``19:30`` on the day of ``today`` (both in ``zone``), ``2 Nov 19:30`` otherwise."""
    here = when.astimezone(zone)
    if today is not None and today.astimezone(zone).date() == here.date():
        return f"{here:%H:%M}"
    return f"{here.day} {here:%b %H:%M}"


def _names(changes: list[dict[str, Any]], detail: bool = True) -> str:
    named = []
    for c in changes[:MAX_NAMED]:
        extra = []
        if detail and c["type"] == "moved" and c.get("distance") is not None:
            extra.append(f"{c['distance']:.1f} m")
        if detail and c.get("near"):
            extra.append(f"near the {c['near']}")
        named.append(c["label"] + (f" ({', '.join(extra)})" if extra else ""))
    more = len(changes) - len(named)
    return ", ".join(named) + (f" and {more} more" if more > 0 else "")


def summary(doc: dict[str, Any], zone: ZoneInfo, fired_at: datetime | None = None) -> str:
    """One short paragraph for a phone: "Missing since 19:30: laptop (near the chair),
    handbag (near the bed). Moved: cup (1.2 m). Not checked: 3 objects (bed, ...)."

    ``doc`` is a ranked answer (``rank_answer``); times are local to ``zone``, the date is
    left out when the reference patrol was on the alarm's day.
    """
    changes = doc.get("changes", [])
    of = {kind: [c for c in changes if c["type"] == kind]
          for kind in ("missing", "new", "moved")}
    unchecked = sorted((c for c in changes if c["type"] == "unobserved"),
                       key=lambda c: -float(c.get("probability") or 0.0))
    if doc.get("from") is None:
        return (f"No patrol before the alarm to compare with: {len(of['new'])} objects "
                "mapped by the first one.")
    since = _parse(doc["from"].get("started_at"))
    when = f" since {local_time(since, zone, fired_at)}" if since is not None else ""
    parts = []
    if of["missing"]:
        parts.append(f"Missing{when}: {_names(of['missing'])}.")
    if of["new"]:
        parts.append(f"New: {_names(of['new'])}.")
    if of["moved"]:
        parts.append(f"Moved: {_names(of['moved'])}.")
    if not parts:
        parts.append(f"Nothing missing, new or moved{when}.")
    if unchecked:
        labels = list(dict.fromkeys(c["label"] for c in unchecked))
        shown = ", ".join(labels[:MAX_NAMED - 1]) + (", ..." if len(labels) >= MAX_NAMED
                                                       else "")
        n = len(unchecked)
        parts.append(f"Not checked: {n} object{'s' if n != 1 else ''} ({shown}).")
    return " ".join(parts)
