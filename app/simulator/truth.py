"""Ground truth: the expected change entries of a session pair, and movability.

Implements the "Ground-truth rules" of the sim-public README. An instance's place is
observed in a session when it is visible in at least `min_frames` frames; a case whose
type would change if one frame were enough is borderline and becomes `dont_care`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

from app.simulator.world import Instance, Vec3

PlaceFrames = Callable[[Sequence[Vec3], Sequence[int]], list[int]]
"""Counts, for points with their owner gt_ids, the frames of a session that see them."""

CHANGE_TYPES = ("new", "missing", "moved", "unobserved", "unchanged", "dont_care")
NEVER_OBSERVED = "never observed up to `from`"
BORDERLINE = "deciding place seen in only 1 frame"


@dataclass(frozen=True)
class TruthRules:
    """Thresholds of the ground-truth rules."""

    min_frames: int = 2
    move_threshold: float = 0.3
    borderline_dont_care: bool = True


def displacement(a: Instance, b: Instance) -> float:
    """3D distance between two states of an instance."""
    return math.dist(a.position, b.position)


def _rule(present_after: bool, moved_by: float, vis_before: int, vis_after: int,
          min_frames: int, threshold: float) -> str:
    """Change type of an instance present at `from` (observed up to then)."""
    if not present_after:
        return "missing" if vis_before >= min_frames else "unobserved"
    if moved_by <= threshold:
        return "unchanged" if max(vis_before, vis_after) >= min_frames else "unobserved"
    if vis_after >= min_frames:
        return "moved"
    return "missing" if vis_before >= min_frames else "unobserved"


def pair_entries(
    before: Sequence[Instance],
    after: Sequence[Instance],
    observed_before: Collection[int],
    place_frames: PlaceFrames,
    rules: TruthRules = TruthRules(),
) -> list[dict[str, object]]:
    """The entries of a pair: `before`/`after` are the instance lists at `from` and `to`.

    `observed_before` holds the gt_ids observed in some session up to `from`;
    `place_frames` counts visibility in the frames of `to`.
    """
    old = {i.gt_id: i for i in before}
    points: list[Vec3] = []
    owners: list[int] = []
    slots: dict[tuple[int, str], int] = {}
    for inst in after:
        prev = old.get(inst.gt_id)
        if prev is not None and prev.present:
            slots[(inst.gt_id, "before")] = len(points)
            points.append(prev.position)
            owners.append(inst.gt_id)
        if inst.present:
            slots[(inst.gt_id, "after")] = len(points)
            points.append(inst.position)
            owners.append(inst.gt_id)
    counts = place_frames(points, owners) if points else []

    def frames(gt_id: int, which: str) -> int:
        """Frames of `to` seeing the instance's place before/after."""
        slot = slots.get((gt_id, which))
        return 0 if slot is None else int(counts[slot])

    entries: list[dict[str, object]] = []
    for inst in sorted(after, key=lambda i: i.gt_id):
        prev = old.get(inst.gt_id)
        was_present = prev is not None and prev.present
        if not was_present and not inst.present:
            continue
        vb, va = frames(inst.gt_id, "before"), frames(inst.gt_id, "after")
        moved_by = displacement(prev, inst) if prev is not None and was_present else 0.0
        reason: str | None = None
        nominal: str | None = None
        if was_present:
            if inst.gt_id not in observed_before:
                kind, reason = "dont_care", NEVER_OBSERVED
            else:
                strict = _rule(inst.present, moved_by, vb, va, rules.min_frames,
                               rules.move_threshold)
                lenient = _rule(inst.present, moved_by, vb, va, 1, rules.move_threshold)
                kind = strict
                if rules.borderline_dont_care and strict != lenient:
                    kind, nominal, reason = "dont_care", strict, BORDERLINE
        else:
            strict_new = va >= rules.min_frames
            if not strict_new and not (rules.borderline_dont_care and va >= 1):
                continue
            kind = "new" if strict_new else "dont_care"
            reason = None if strict_new else BORDERLINE
        shows_after = inst.present and (
            kind in ("moved", "unchanged", "new") or (kind == "dont_care" and reason == BORDERLINE)
        )
        entry: dict[str, object] = {
            "gt_id": inst.gt_id,
            "label": inst.label,
            "furniture": inst.furniture,
            "before": prev.to_json() if prev is not None and was_present else None,
            "after": inst.to_json() if shows_after else None,
            "vis_before_place": vb,
            "vis_after_place": va,
        }
        if was_present and inst.present and kind != "dont_care":
            entry["displacement"] = round(moved_by, 3)
        entry["type"] = kind
        if kind == "dont_care":
            entry["nominal"] = nominal
            entry["reason"] = reason
        entries.append(entry)
    return entries


def count_types(entries: Sequence[dict[str, object]]) -> dict[str, int]:
    """Number of entries per change type (all six keys)."""
    counts = dict.fromkeys(CHANGE_TYPES, 0)
    for e in entries:
        counts[str(e["type"])] += 1
    return counts


def movability(states: Sequence[Sequence[Instance]], threshold: float) -> dict[str, object]:
    """gt/movability.json: per-class move rates and per-instance static flags.

    A transition is a pair of consecutive sessions in which the instance is present at
    the first; it is an event when the instance left or moved more than `threshold`.
    """
    maps = [{i.gt_id: i for i in state} for state in states]
    final = maps[-1]
    per_instance: list[dict[str, object]] = []
    per_class: dict[str, dict[str, float]] = {}
    for gt_id in sorted(final):
        last = final[gt_id]
        events: list[list[object]] = []
        transitions = 0
        for k in range(1, len(states)):
            prev = maps[k - 1].get(gt_id)
            if prev is None or not prev.present:
                continue
            cur = maps[k][gt_id]
            transitions += 1
            if not cur.present:
                events.append([k, "removed"])
            elif displacement(prev, cur) > threshold:
                events.append([k, "moved"])
        stats = per_class.setdefault(last.label, {"events": 0, "transitions": 0, "instances": 0})
        stats["events"] += len(events)
        stats["transitions"] += transitions
        stats["instances"] += 1
        per_instance.append({
            "gt_id": gt_id,
            "label": last.label,
            "static": not events,
            "present_at_end": last.present,
            "last_position": [round(v, 4) for v in last.position],
            "events": events,
            "born": last.born,
        })
    classes = {
        label: {
            "rate": round(s["events"] / s["transitions"], 4) if s["transitions"] else 0.0,
            "events": int(s["events"]),
            "transitions": int(s["transitions"]),
            "instances": int(s["instances"]),
        }
        for label, s in sorted(per_class.items())
    }
    return {"per_class": classes, "instances": per_instance}
