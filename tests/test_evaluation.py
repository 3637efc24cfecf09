"""Tests for app.evaluation: tiny hand-made cases plus a check on the public ground truth."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import pytest

from app.evaluation import (
    PairScore,
    Score,
    StaticScore,
    TypeScore,
    score_movability,
    score_pair,
    score_pairs,
    score_static,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = Path(os.environ.get("OBJMAP_SHARED_DIR", REPO_ROOT.parent / "shared"))
PUBLIC_A_GT = SHARED_DIR / "data" / "sim-public" / "public-a" / "gt"


def pose(x: float, y: float, z: float = 0.5) -> dict[str, Any]:
    return {"position": [x, y, z], "size": [0.1, 0.1, 0.1], "yaw": 0.0}


def entry(
    type_: str,
    label: str,
    before: tuple[float, float] | None = None,
    after: tuple[float, float] | None = None,
    gt_id: int = 0,
) -> dict[str, Any]:
    return {
        "gt_id": gt_id,
        "type": type_,
        "label": label,
        "before": pose(*before) if before else None,
        "after": pose(*after) if after else None,
    }


def change(
    type_: str,
    label: str,
    before: tuple[float, float] | None = None,
    after: tuple[float, float] | None = None,
) -> dict[str, Any]:
    return {
        "type": type_,
        "label": label,
        "object_id": f"{type_}-{label}",
        "before": pose(*before) if before else None,
        "after": pose(*after) if after else None,
        "probability": 0.5,
    }


def gt_pair(*entries: dict[str, Any]) -> dict[str, Any]:
    return {"from": 0, "to": 1, "kind": "consecutive", "entries": list(entries)}


def diff(*changes: dict[str, Any]) -> dict[str, Any]:
    return {"changes": list(changes), "counts": {}}


def counts(score: PairScore, type_: str) -> tuple[int, int, int]:
    s = score.per_type[type_]
    return s.tp, s.fp, s.fn


def perfect_diff(pair: dict[str, Any]) -> dict[str, Any]:
    """A diff reporting exactly the ground truth's new/missing/moved/unobserved entries."""
    return {
        "changes": [
            {
                "type": e["type"],
                "label": e["label"],
                "object_id": str(e["gt_id"]),
                "before": e["before"] if e["type"] != "new" else None,
                "after": e["after"] if e["type"] in ("new", "moved") else None,
                "probability": 0.5,
            }
            for e in pair["entries"]
            if e["type"] in ("new", "missing", "moved", "unobserved")
        ],
        "counts": pair.get("counts", {}),
    }


MIXED_GT = gt_pair(
    entry("new", "cup", after=(1, 1), gt_id=1),
    entry("missing", "laptop", before=(3, 3), gt_id=2),
    entry("moved", "chair", before=(5, 5), after=(7, 5), gt_id=3),
    entry("unobserved", "bed", before=(9, 9), gt_id=4),
    entry("unchanged", "tv", before=(0, 9), after=(0, 9), gt_id=5),
)


def test_perfect_prediction_scores_one() -> None:
    score = score_pair(perfect_diff(MIXED_GT), MIXED_GT)
    for type_ in ("new", "missing", "moved", "unobserved"):
        assert counts(score, type_) == (1, 0, 0)
    assert score.f1 == 1.0
    assert score.false_missing == 0
    assert {m.gt_id for m in score.matches} == {1, 2, 3, 4}


def test_small_position_error_still_matches() -> None:
    pred = diff(change("new", "cup", after=(1.3, 1.3)))
    assert counts(score_pair(pred, MIXED_GT), "new") == (1, 0, 0)
    far = diff(change("new", "cup", after=(1.4, 1.4)))
    assert counts(score_pair(far, MIXED_GT), "new") == (0, 1, 1)


def test_wrong_label_is_fp_and_fn() -> None:
    gt = gt_pair(entry("missing", "laptop", before=(3, 3)))
    score = score_pair(diff(change("missing", "book", before=(3, 3))), gt)
    assert counts(score, "missing") == (0, 1, 1)
    assert score.f1 == 0.0
    assert score.false_positives == (0,)
    assert score.false_negatives == (0,)


def test_wrong_type_is_fp_and_fn() -> None:
    gt = gt_pair(entry("missing", "laptop", before=(3, 3)))
    score = score_pair(diff(change("unobserved", "laptop", before=(3, 3))), gt)
    assert counts(score, "missing") == (0, 0, 1)
    assert counts(score, "unobserved") == (0, 1, 0)


def test_unknown_label_matches_any() -> None:
    gt = gt_pair(entry("new", "backpack", after=(2, 2)))
    score = score_pair(diff(change("new", "unknown", after=(2.1, 2))), gt)
    assert counts(score, "new") == (1, 0, 0)


def test_exact_label_preferred_over_unknown_on_tie() -> None:
    gt = gt_pair(entry("new", "cup", after=(2, 2), gt_id=7))
    pred = diff(change("new", "unknown", after=(2, 2)), change("new", "cup", after=(2, 2)))
    score = score_pair(pred, gt)
    assert [m.prediction for m in score.matches] == [1]
    assert score.false_positives == (0,)


def test_dont_care_predictions_are_ignored() -> None:
    gt = gt_pair(
        entry("dont_care", "chair", before=(4, 4), gt_id=9),
        entry("new", "cup", after=(1, 1), gt_id=1),
    )
    pred = diff(
        change("new", "cup", after=(1, 1)),
        change("new", "chair", after=(4.2, 4)),
        change("missing", "chair", before=(4, 4.1)),
        change("new", "book", after=(4, 4)),
    )
    score = score_pair(pred, gt)
    assert score.ignored == (1, 2)
    assert counts(score, "new") == (1, 1, 0)
    assert counts(score, "missing") == (0, 0, 0)
    assert score.false_positives == (3,)


def test_dont_care_does_not_steal_a_true_positive() -> None:
    gt = gt_pair(
        entry("dont_care", "cup", before=(1, 1.1), gt_id=9),
        entry("new", "cup", after=(1, 1), gt_id=1),
    )
    score = score_pair(diff(change("new", "cup", after=(1, 1.05))), gt)
    assert counts(score, "new") == (1, 0, 0)
    assert score.ignored == ()


def test_moved_needs_both_positions() -> None:
    gt = gt_pair(entry("moved", "chair", before=(5, 5), after=(7, 5)))
    wrong_after = score_pair(diff(change("moved", "chair", before=(5, 5), after=(8, 5))), gt)
    assert counts(wrong_after, "moved") == (0, 1, 1)
    wrong_before = score_pair(diff(change("moved", "chair", before=(6, 5), after=(7, 5))), gt)
    assert counts(wrong_before, "moved") == (0, 1, 1)
    no_after = score_pair(diff(change("moved", "chair", before=(5, 5))), gt)
    assert counts(no_after, "moved") == (0, 1, 1)
    both = score_pair(diff(change("moved", "chair", before=(5.2, 5), after=(7, 5.3))), gt)
    assert counts(both, "moved") == (1, 0, 0)
    assert both.matches[0].distance == pytest.approx(0.3)


def test_false_missing_counted() -> None:
    gt = gt_pair(
        entry("unobserved", "bed", before=(9, 9), gt_id=4),
        entry("unchanged", "tv", before=(0, 9), after=(0, 9), gt_id=5),
        entry("moved", "cup", before=(3, 3), after=(6, 6), gt_id=6),
        entry("missing", "laptop", before=(1, 1), gt_id=7),
    )
    pred = diff(
        change("missing", "bed", before=(9, 9)),
        change("missing", "unknown", before=(0.1, 9)),
        change("missing", "cup", before=(3, 3)),
        change("missing", "laptop", before=(1, 1)),
        change("missing", "tv", before=(5, 5)),
    )
    score = score_pair(pred, gt)
    assert score.false_missing == 2
    assert score.false_missing_gt_ids == (4, 5)
    assert counts(score, "missing") == (1, 4, 0)
    assert counts(score, "unobserved") == (0, 0, 1)
    assert counts(score, "moved") == (0, 0, 1)


def test_false_missing_is_one_to_one() -> None:
    gt = gt_pair(entry("unchanged", "tv", before=(0, 9), after=(0, 9), gt_id=5))
    pred = diff(change("missing", "tv", before=(0, 9)), change("missing", "tv", before=(0, 9.1)))
    assert score_pair(pred, gt).false_missing == 1


def test_greedy_one_to_one() -> None:
    gt = gt_pair(
        entry("new", "cup", after=(0, 0), gt_id=1),
        entry("new", "cup", after=(0.4, 0), gt_id=2),
    )
    pred = diff(
        change("new", "cup", after=(0.3, 0)),
        change("new", "cup", after=(-0.05, 0)),
        change("new", "cup", after=(0.35, 0)),
    )
    score = score_pair(pred, gt)
    assert counts(score, "new") == (2, 1, 0)
    assert {(m.prediction, m.gt_id) for m in score.matches} == {(1, 1), (2, 2)}
    assert score.false_positives == (0,)


def test_greedy_takes_the_closest_pair_first() -> None:
    gt = gt_pair(
        entry("new", "cup", after=(0, 0), gt_id=1),
        entry("new", "cup", after=(0.45, 0), gt_id=2),
    )
    pred = diff(change("new", "cup", after=(0.1, 0)), change("new", "cup", after=(0.3, 0)))
    score = score_pair(pred, gt)
    assert {(m.prediction, m.gt_id) for m in score.matches} == {(0, 1), (1, 2)}


def test_unscored_types_are_counted_not_scored() -> None:
    gt = gt_pair(entry("unchanged", "tv", before=(0, 9), after=(0, 9)))
    score = score_pair(diff(change("unchanged", "tv", before=(0, 9), after=(0, 9))), gt)
    assert score.unscored == 1
    assert score.false_positives == ()
    assert score.f1 == 1.0


def test_type_score_conventions() -> None:
    assert TypeScore().f1 == 1.0
    assert TypeScore(fn=2).precision == 0.0
    assert TypeScore(fp=1).recall == 0.0
    s = TypeScore(tp=3, fp=1, fn=2)
    assert s.precision == pytest.approx(0.75)
    assert s.recall == pytest.approx(0.6)
    assert s.f1 == pytest.approx(2 * 0.75 * 0.6 / 1.35)


def test_score_pairs_aggregates_micro() -> None:
    first = score_pair(perfect_diff(MIXED_GT), MIXED_GT)
    gt = gt_pair(entry("new", "cup", after=(1, 1)), entry("missing", "bed", before=(9, 9)))
    pred = diff(change("new", "book", after=(1, 1)), change("missing", "bed", before=(9, 9)))
    score = score_pairs([(perfect_diff(MIXED_GT), MIXED_GT), (pred, gt)])
    assert isinstance(score, Score)
    assert len(score.pairs) == 2
    assert score.pairs[0] == first
    assert (score.per_type["new"].tp, score.per_type["new"].fp) == (1, 1)
    assert score.per_type["new"].fn == 1
    assert score.per_type["missing"].tp == 2
    assert (score.overall.tp, score.overall.fp, score.overall.fn) == (4, 1, 1)
    assert score.f1 == pytest.approx(8 / 10)
    encoded = json.loads(json.dumps(score.as_dict()))
    assert encoded["pairs"][1]["per_type"]["new"] == {
        "tp": 0,
        "fp": 1,
        "fn": 1,
        "precision": 0.0,
        "recall": 0.0,
        "f1": 0.0,
    }
    assert score.summary().startswith("F1 0.800 ")
    assert "pairs 2" in score.summary()
    assert score.pairs[1].summary().startswith("0->1 F1 ")


def test_score_movability() -> None:
    gt = {"per_class": {"cup": {"rate": 0.5}, "bed": {"rate": 0.0}, "chair": {"rate": 0.1}}}
    pred = [
        {"label": "cup", "movability": 0.9, "objects": 3},
        {"label": "chair", "movability": 0.2, "objects": 4},
        {"label": "bed", "movability": 0.01, "objects": 1},
        {"label": "ghost", "movability": 0.5, "objects": 1},
    ]
    assert score_movability(pred, gt) == pytest.approx(1.0)
    reversed_pred = [{**p, "movability": 1 - p["movability"]} for p in pred]
    assert score_movability(reversed_pred, gt) == pytest.approx(-1.0)
    assert math.isnan(score_movability(pred[:1], gt))


def test_score_static() -> None:
    gt = {
        "instances": [
            {"gt_id": 0, "label": "couch", "static": True, "last_position": [2, 0.5, 0.4]},
            {"gt_id": 1, "label": "cup", "static": False, "last_position": [1, 1, 0.8]},
            {"gt_id": 2, "label": "cup", "static": True, "last_position": [1.3, 1, 0.8]},
            {"gt_id": 3, "label": "bed", "static": True, "last_position": [5, 5, 0.3]},
            {"gt_id": 4, "label": "bowl", "static": False, "last_position": [7, 7, 0.8]},
            {"gt_id": 5, "label": "tv", "static": True, "last_position": None},
        ]
    }
    objects = [
        {"label": "couch", "position": [2.1, 0.5, 0.4], "probability": 0.9},
        {"label": "cup", "position": [1.05, 1, 0.8], "probability": 0.2},
        {"label": "cup", "position": [1.2, 1, 0.8], "probability": 0.3},
        {"label": "book", "position": [5, 5, 0.3], "probability": 0.9},
    ]
    score = score_static(objects, gt)
    assert isinstance(score, StaticScore)
    assert score.instances == 5
    assert score.matched == 3
    assert score.matched_correct == 2
    assert score.unmatched == 2
    assert score.unmatched_static == 1
    assert score.correct == 3
    assert score.accuracy == pytest.approx(0.6)
    assert json.loads(json.dumps(score.as_dict()))["unmatched"] == 2
    assert "0.600" in score.summary()


def test_public_a_perfect_diff_scores_one() -> None:
    pairs_file = PUBLIC_A_GT / "pairs.json"
    if not pairs_file.is_file():
        pytest.skip(f"../shared/data not found: {pairs_file} (set OBJMAP_SHARED_DIR)")
    pairs = json.loads(pairs_file.read_text())
    score = score_pairs([(perfect_diff(p), p) for p in pairs])
    assert score.f1 == 1.0
    assert score.false_missing == 0
    for type_ in ("new", "missing", "moved", "unobserved"):
        s = score.per_type[type_]
        assert (s.fp, s.fn) == (0, 0)
        assert s.tp == sum(p["counts"][type_] for p in pairs)
    assert score.overall.tp > 0

    movability_file = PUBLIC_A_GT / "movability.json"
    movability = json.loads(movability_file.read_text())
    predicted = [
        {"label": label, "movability": c["rate"], "objects": c["instances"]}
        for label, c in movability["per_class"].items()
    ]
    assert score_movability(predicted, movability) == pytest.approx(1.0)
    objects = [
        {
            "label": inst["label"],
            "position": inst["last_position"],
            "probability": 0.9 if inst["static"] else 0.1,
        }
        for inst in movability["instances"]
        if inst["present_at_end"]
    ]
    static = score_static(objects, movability)
    assert static.accuracy == 1.0
    assert static.unmatched_static == 0
