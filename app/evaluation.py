"""Score a server's answers against simulator ground truth.

Implements the rules of "How the evaluation scores a server" in
``sim-public/README.md``. Everything here is pure: plain dicts in (the contract's JSON
documents and the ``gt/*.json`` files), frozen dataclasses out.

Change matching, per evaluation pair:

1. For each scored type (``new``, ``missing``, ``moved``, ``unobserved``), predicted
   changes are matched to ground-truth entries of the same type. A candidate pair needs a
   compatible label (equal, or the predicted label is ``unknown``) and the relevant
   position(s) within ``match_radius`` (3-D Euclidean): ``before`` for missing/unobserved,
   ``after`` for new, both for moved (the pair's distance is then the larger of the two).
   Candidates are taken greedily by increasing distance (ties: exact label first, then
   input order), one-to-one. Matched predictions are TP, unmatched entries FN.
2. A prediction left unmatched is *ignored* (neither TP nor FP) when it lies at a
   ``dont_care`` instance: label compatible and any of its relevant positions within the
   radius of any position (``before`` or ``after``) the dont_care entry has. This is not
   one-to-one: several predictions may be ignored at one dont_care instance. Every other
   unmatched prediction is a FP, including one lacking the position its type needs.
3. ``false_missing``: among the FP ``missing`` predictions, those matched (greedy,
   one-to-one, label compatible, ``before`` within the radius) to a ground-truth
   ``unobserved`` or ``unchanged`` entry. They stay FP as well.

Predictions with any other type are not scored and only counted (``unscored``).

Precision/recall/F1 follow ``tp / (tp + fp)``, ``tp / (tp + fn)`` and
``2 tp / (2 tp + fp + fn)``; a type with nothing predicted and nothing to find scores 1.0,
otherwise an empty denominator scores 0.0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import spearmanr

SCORED_TYPES: tuple[str, ...] = ("new", "missing", "moved", "unobserved")
OVERALL_TYPES: tuple[str, ...] = ("new", "missing", "moved")
UNKNOWN_LABEL = "unknown"
DEFAULT_RADIUS = 0.5
STATIC_THRESHOLD = 0.5

_RELEVANT: dict[str, tuple[str, ...]] = {
    "new": ("after",),
    "missing": ("before",),
    "unobserved": ("before",),
    "moved": ("before", "after"),
}
_FALSE_MISSING_GT_TYPES = frozenset({"unobserved", "unchanged"})


@dataclass(frozen=True)
class TypeScore:
    """TP/FP/FN counts of one change type (or of a group of types)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0

    @property
    def precision(self) -> float:
        """tp / (tp + fp); 1.0 when nothing was predicted and nothing was missed."""
        if self.tp + self.fp:
            return self.tp / (self.tp + self.fp)
        return 1.0 if self.fn == 0 else 0.0

    @property
    def recall(self) -> float:
        """tp / (tp + fn); 1.0 when there was nothing to find and nothing predicted."""
        if self.tp + self.fn:
            return self.tp / (self.tp + self.fn)
        return 1.0 if self.fp == 0 else 0.0

    @property
    def f1(self) -> float:
        """2 tp / (2 tp + fp + fn); 1.0 when all three counts are zero."""
        denominator = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / denominator if denominator else 1.0

    def __add__(self, other: TypeScore) -> TypeScore:
        return TypeScore(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    def as_dict(self) -> dict[str, Any]:
        """Counts and rates as a JSON-ready dict."""
        return {
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
        }


@dataclass(frozen=True)
class Match:
    """One predicted change matched to one ground-truth entry."""

    type: str
    prediction: int
    gt_id: Any
    distance: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "type": self.type,
            "prediction": self.prediction,
            "gt_id": self.gt_id,
            "distance": self.distance,
        }


class _Totals:
    """Overall counts and F1 of anything with per-type scores."""

    per_type: Mapping[str, TypeScore]

    @property
    def overall(self) -> TypeScore:
        """Micro-summed counts over new + missing + moved."""
        return _sum_types(self.per_type, OVERALL_TYPES)

    @property
    def f1(self) -> float:
        """Overall (micro) F1 over new + missing + moved."""
        return self.overall.f1

    def _totals_dict(self) -> dict[str, Any]:
        return {
            "f1": self.f1,
            "overall": self.overall.as_dict(),
            "per_type": {t: s.as_dict() for t, s in self.per_type.items()},
        }


@dataclass(frozen=True)
class PairScore(_Totals):
    """Result of one evaluation pair.

    ``false_positives`` and ``ignored`` hold indices into the diff's ``changes``;
    ``false_negatives`` and ``false_missing_gt_ids`` hold ground-truth ``gt_id``s (or the
    entry index when an entry has no ``gt_id``).
    """

    from_session: Any
    to_session: Any
    kind: str | None
    per_type: Mapping[str, TypeScore]
    matches: tuple[Match, ...] = ()
    false_positives: tuple[int, ...] = ()
    false_negatives: tuple[Any, ...] = ()
    ignored: tuple[int, ...] = ()
    false_missing_gt_ids: tuple[Any, ...] = ()
    unscored: int = 0

    @property
    def false_missing(self) -> int:
        """Predicted ``missing`` where the ground truth says unobserved or unchanged."""
        return len(self.false_missing_gt_ids)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "from": self.from_session,
            "to": self.to_session,
            "kind": self.kind,
            **self._totals_dict(),
            "false_missing": self.false_missing,
            "false_missing_gt_ids": list(self.false_missing_gt_ids),
            "matches": [m.as_dict() for m in self.matches],
            "false_positives": list(self.false_positives),
            "false_negatives": list(self.false_negatives),
            "ignored": list(self.ignored),
            "unscored": self.unscored,
        }

    def summary(self) -> str:
        """One line: pair, overall F1, per-type ``F1 [tp/fp/fn]``, false_missing."""
        return (
            f"{self.from_session}->{self.to_session} F1 {self.f1:.3f} "
            f"{_types_summary(self.per_type)} false_missing {self.false_missing}"
        )


@dataclass(frozen=True)
class Score(_Totals):
    """Result over several evaluation pairs (counts summed across pairs)."""

    per_type: Mapping[str, TypeScore]
    pairs: tuple[PairScore, ...] = field(default=())

    @property
    def false_missing(self) -> int:
        """Total false_missing over all pairs."""
        return sum(p.false_missing for p in self.pairs)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict, including the per-pair breakdown."""
        return {
            **self._totals_dict(),
            "false_missing": self.false_missing,
            "pairs": [p.as_dict() for p in self.pairs],
        }

    def summary(self) -> str:
        """One line: overall F1, per-type ``F1 [tp/fp/fn]``, false_missing, pairs."""
        return (
            f"F1 {self.f1:.3f} {_types_summary(self.per_type)} "
            f"false_missing {self.false_missing} pairs {len(self.pairs)}"
        )


@dataclass(frozen=True)
class StaticScore:
    """Static classification of ``/objects`` against ``gt/movability.json`` instances.

    Unmatched ground-truth instances count as predicted non-static: wrong if the
    instance is static, right otherwise. ``matched_accuracy`` uses matched ones only.
    """

    instances: int
    correct: int
    matched: int
    matched_correct: int
    unmatched_static: int

    @property
    def unmatched(self) -> int:
        """Ground-truth instances with no predicted object of that label nearby."""
        return self.instances - self.matched

    @property
    def accuracy(self) -> float:
        """correct / instances (nan without instances)."""
        return self.correct / self.instances if self.instances else math.nan

    @property
    def matched_accuracy(self) -> float:
        """Accuracy over matched instances only (nan when none matched)."""
        return self.matched_correct / self.matched if self.matched else math.nan

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (nan becomes None)."""
        return {
            "instances": self.instances,
            "correct": self.correct,
            "accuracy": _nan_to_none(self.accuracy),
            "matched": self.matched,
            "matched_correct": self.matched_correct,
            "matched_accuracy": _nan_to_none(self.matched_accuracy),
            "unmatched": self.unmatched,
            "unmatched_static": self.unmatched_static,
        }

    def summary(self) -> str:
        """One line: accuracy, correct/instances, unmatched."""
        return (
            f"static accuracy {self.accuracy:.3f} ({self.correct}/{self.instances}), "
            f"unmatched {self.unmatched} ({self.unmatched_static} static)"
        )


def score_pair(
    diff: Mapping[str, Any], gt_pair: Mapping[str, Any], match_radius: float = DEFAULT_RADIUS
) -> PairScore:
    """Score one diff document against one ``gt/pairs.json`` pair (see module doc)."""
    changes: list[Mapping[str, Any]] = list(diff.get("changes") or [])
    entries: list[Mapping[str, Any]] = list(gt_pair.get("entries") or [])
    gt_ids = [entry.get("gt_id", index) for index, entry in enumerate(entries)]

    per_type: dict[str, TypeScore] = {}
    matches: list[Match] = []
    unmatched_preds: list[int] = []
    false_negatives: list[Any] = []
    for change_type in SCORED_TYPES:
        preds = [i for i, c in enumerate(changes) if c.get("type") == change_type]
        gts = [j for j, e in enumerate(entries) if e.get("type") == change_type]
        keys = _RELEVANT[change_type]
        candidates = []
        for i in preds:
            for j in gts:
                distance = _distance(changes[i], entries[j], keys, keys, match_radius)
                if distance is not None and _label_ok(changes[i], entries[j]):
                    candidates.append((distance, i, j))
        pairs = _greedy(candidates, changes, entries)
        matched_preds = {i for _, i, _ in pairs}
        matched_gts = {j for _, _, j in pairs}
        matches.extend(Match(change_type, i, gt_ids[j], d) for d, i, j in pairs)
        unmatched_preds.extend(i for i in preds if i not in matched_preds)
        false_negatives.extend(gt_ids[j] for j in gts if j not in matched_gts)
        per_type[change_type] = TypeScore(tp=len(pairs), fp=0, fn=len(gts) - len(matched_gts))

    dont_cares = [e for e in entries if e.get("type") == "dont_care"]
    ignored = sorted(
        i for i in unmatched_preds if _at_dont_care(changes[i], dont_cares, match_radius)
    )
    false_positives = sorted(set(unmatched_preds) - set(ignored))
    for i in false_positives:
        change_type = changes[i]["type"]
        current = per_type[change_type]
        per_type[change_type] = TypeScore(current.tp, current.fp + 1, current.fn)

    false_missing = _false_missing(
        [i for i in false_positives if changes[i]["type"] == "missing"],
        changes,
        entries,
        match_radius,
    )
    unscored = sum(1 for c in changes if c.get("type") not in SCORED_TYPES)
    matches.sort(key=lambda m: (SCORED_TYPES.index(m.type), m.prediction))
    return PairScore(
        from_session=gt_pair.get("from"),
        to_session=gt_pair.get("to"),
        kind=gt_pair.get("kind"),
        per_type=per_type,
        matches=tuple(matches),
        false_positives=tuple(false_positives),
        false_negatives=tuple(false_negatives),
        ignored=tuple(ignored),
        false_missing_gt_ids=tuple(gt_ids[j] for j in false_missing),
        unscored=unscored,
    )


def score_pairs(
    pairs: Iterable[tuple[Mapping[str, Any], Mapping[str, Any]]],
    match_radius: float = DEFAULT_RADIUS,
) -> Score:
    """Score ``(diff, gt_pair)`` tuples; TP/FP/FN are summed per type across pairs."""
    pair_scores = tuple(score_pair(d, g, match_radius) for d, g in pairs)
    per_type = {t: sum((p.per_type[t] for p in pair_scores), TypeScore()) for t in SCORED_TYPES}
    return Score(per_type=per_type, pairs=pair_scores)


def score_movability(
    movability: Sequence[Mapping[str, Any]], gt_movability: Mapping[str, Any]
) -> float:
    """Spearman correlation of predicted ``movability`` with the ground-truth move ``rate``.

    Over the classes present in both (a label listed twice uses the mean of its values;
    null values are skipped). nan when fewer than two such classes or either side is
    constant.
    """
    values: dict[str, list[float]] = {}
    for item in movability:
        value = item.get("movability")
        if item.get("label") is not None and isinstance(value, int | float):
            values.setdefault(str(item["label"]), []).append(float(value))
    per_class: Mapping[str, Mapping[str, Any]] = gt_movability.get("per_class") or {}
    common = sorted(label for label in values if per_class.get(label, {}).get("rate") is not None)
    predicted = [float(np.mean(values[label])) for label in common]
    truth = [float(per_class[label]["rate"]) for label in common]
    if len(common) < 2 or len(set(predicted)) < 2 or len(set(truth)) < 2:
        return math.nan
    return float(spearmanr(predicted, truth).statistic)


def score_static(
    objects: Sequence[Mapping[str, Any]],
    gt_movability: Mapping[str, Any],
    radius: float = DEFAULT_RADIUS,
) -> StaticScore:
    """Static accuracy of ``/objects`` (probability > 0.5 = static) vs. instance ``static``.

    Each ground-truth instance with a ``last_position`` is matched to the nearest predicted
    object of the same label within ``radius`` (greedy by distance, one-to-one).
    """
    instances = [
        inst
        for inst in gt_movability.get("instances") or []
        if inst.get("last_position") is not None
    ]
    candidates = []
    for j, inst in enumerate(instances):
        gt_position = _as_vector(inst["last_position"])
        for i, obj in enumerate(objects):
            position = _as_vector(obj.get("position"))
            if position is None or gt_position is None or obj.get("label") != inst["label"]:
                continue
            distance = float(np.linalg.norm(position - gt_position))
            if distance <= radius:
                candidates.append((distance, i, j))
    candidates.sort()
    used_objects: set[int] = set()
    assigned: dict[int, int] = {}
    for _, i, j in candidates:
        if i not in used_objects and j not in assigned:
            used_objects.add(i)
            assigned[j] = i

    correct = matched_correct = unmatched_static = 0
    for j, inst in enumerate(instances):
        is_static = bool(inst.get("static"))
        if j in assigned:
            probability = objects[assigned[j]].get("probability")
            predicted = probability is not None and float(probability) > STATIC_THRESHOLD
            hit = predicted == is_static
            matched_correct += hit
        else:
            hit = not is_static
            unmatched_static += is_static
        correct += hit
    return StaticScore(
        instances=len(instances),
        correct=correct,
        matched=len(assigned),
        matched_correct=matched_correct,
        unmatched_static=unmatched_static,
    )


def _as_vector(position: Any) -> np.ndarray | None:
    if position is None:
        return None
    vector = np.asarray(position, dtype=float)
    if vector.ndim != 1 or vector.size == 0 or not np.all(np.isfinite(vector)):
        return None
    return vector


def _position(item: Mapping[str, Any], key: str) -> np.ndarray | None:
    pose = item.get(key)
    if not isinstance(pose, Mapping):
        return None
    return _as_vector(pose.get("position"))


def _distance(
    pred: Mapping[str, Any],
    gt: Mapping[str, Any],
    pred_keys: Sequence[str],
    gt_keys: Sequence[str],
    radius: float,
) -> float | None:
    """Largest distance over the paired keys, or None if any is absent or beyond radius."""
    worst = 0.0
    for pred_key, gt_key in zip(pred_keys, gt_keys, strict=True):
        a, b = _position(pred, pred_key), _position(gt, gt_key)
        if a is None or b is None or a.shape != b.shape:
            return None
        distance = float(np.linalg.norm(a - b))
        if distance > radius:
            return None
        worst = max(worst, distance)
    return worst


def _label_ok(pred: Mapping[str, Any], gt: Mapping[str, Any]) -> bool:
    label = pred.get("label")
    return label == UNKNOWN_LABEL or label == gt.get("label")


def _greedy(
    candidates: list[tuple[float, int, int]],
    preds: Sequence[Mapping[str, Any]],
    gts: Sequence[Mapping[str, Any]],
) -> list[tuple[float, int, int]]:
    """One-to-one pairs by increasing distance; ties prefer an exact label."""

    def key(candidate: tuple[float, int, int]) -> tuple[float, bool, int, int]:
        distance, i, j = candidate
        return distance, preds[i].get("label") != gts[j].get("label"), i, j

    candidates = sorted(candidates, key=key)
    used_preds: set[int] = set()
    used_gts: set[int] = set()
    chosen = []
    for distance, i, j in candidates:
        if i not in used_preds and j not in used_gts:
            used_preds.add(i)
            used_gts.add(j)
            chosen.append((distance, i, j))
    return chosen


def _at_dont_care(
    pred: Mapping[str, Any], dont_cares: Sequence[Mapping[str, Any]], radius: float
) -> bool:
    keys = _RELEVANT.get(str(pred.get("type")), ())
    for entry in dont_cares:
        if not _label_ok(pred, entry):
            continue
        for pred_key in keys:
            for gt_key in ("before", "after"):
                if _distance(pred, entry, (pred_key,), (gt_key,), radius) is not None:
                    return True
    return False


def _false_missing(
    fp_missing: Sequence[int],
    changes: Sequence[Mapping[str, Any]],
    entries: Sequence[Mapping[str, Any]],
    radius: float,
) -> list[int]:
    """Entry indices (unobserved/unchanged) matched one-to-one by FP missing predictions."""
    targets = [j for j, e in enumerate(entries) if e.get("type") in _FALSE_MISSING_GT_TYPES]
    candidates = []
    for i in fp_missing:
        for j in targets:
            distance = _distance(changes[i], entries[j], ("before",), ("before",), radius)
            if distance is not None and _label_ok(changes[i], entries[j]):
                candidates.append((distance, i, j))
    return sorted(j for _, _, j in _greedy(candidates, changes, entries))


def _sum_types(per_type: Mapping[str, TypeScore], types: Iterable[str]) -> TypeScore:
    return sum((per_type.get(t, TypeScore()) for t in types), TypeScore())


def _types_summary(per_type: Mapping[str, TypeScore]) -> str:
    return " ".join(f"{t} {s.f1:.2f} [{s.tp}/{s.fp}/{s.fn}]" for t, s in per_type.items())


def _nan_to_none(value: float) -> float | None:
    return None if math.isnan(value) else value
