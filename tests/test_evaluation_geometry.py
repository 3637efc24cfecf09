"""The seed-004-style geometric evaluation on its quick scenes: one rendered YCB room and
the real kitchen with the mustard bottle inserted (both ways) and unchanged."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.evaluation_geometry import (
    Detections,
    TrueChange,
    evaluate_geometry,
    markdown_table,
    score,
)
from tests.conftest import shared_data

Rows = dict[tuple[str, str], dict[str, Any]]


@pytest.fixture(scope="module")
def rows() -> Rows:
    shared = shared_data("real").parents[1]
    return {(r["scene"], r["method"]): r for r in evaluate_geometry(shared, quick=True)}


def test_every_scene_has_both_methods_with_metrics_in_range(rows: Rows) -> None:
    scenes = {scene for scene, _ in rows}
    assert scenes == {"room seed 0", "kitchen + YcbMustardBottle (new)",
                      "kitchen − YcbMustardBottle (missing)", "kitchen unchanged"}
    for scene in scenes:
        for method in ("pipeline", "baseline"):
            row = rows[scene, method]
            assert all(0.0 <= row[k] <= 1.0 for k in ("precision", "recall", "f1"))
            assert row["missed"] <= row["objects"] and row["wrong"] <= row["clusters"]
    table = markdown_table(list(rows.values()))
    assert "| kitchen (3) | pipeline |" in table and "| room seed 0 | baseline |" in table


def test_the_pipeline_finds_the_inserted_mustard_both_ways(rows: Rows) -> None:
    for scene, kind in (("kitchen + YcbMustardBottle (new)", "new"),
                        ("kitchen − YcbMustardBottle (missing)", "missing")):
        row = rows[scene, "pipeline"]
        assert row["objects"] == 1 and row["missed"] == 0
        assert row["recall"] >= 0.9                               # measured 0.95
        at_mustard = [d for d in row["detections"] if d["kind"] == kind
                      and np.hypot(d["centroid"][0] + 0.885, d["centroid"][1] - 1.50) < 0.1]
        assert at_mustard
        # local verification and the observed-space test halve the baseline's false clusters
        assert row["wrong"] < rows[scene, "baseline"]["wrong"]
        assert row["precision"] > rows[scene, "baseline"]["precision"]


def test_the_kitchen_pair_with_the_mustard_has_no_wrong_detection(rows: Rows) -> None:
    assert rows["kitchen + YcbMustardBottle (new)", "pipeline"]["wrong"] == 0
    assert rows["kitchen unchanged", "pipeline"]["clusters"] == 0


def test_the_rendered_room_scores_above_the_baseline(rows: Rows) -> None:
    pipeline, baseline = rows["room seed 0", "pipeline"], rows["room seed 0", "baseline"]
    assert pipeline["objects"] == 4 and pipeline["missed"] <= 1        # measured 0
    assert pipeline["f1"] >= 0.45                                      # measured 0.56
    assert pipeline["f1"] > baseline["f1"] and pipeline["wrong"] < baseline["wrong"]


def test_a_scene_without_change_has_no_true_positive_and_every_cluster_is_wrong(
        rows: Rows) -> None:
    for method in ("pipeline", "baseline"):
        row = rows["kitchen unchanged", method]
        assert row["objects"] == 0 and row["missed"] == 0
        assert row["wrong"] == row["clusters"]
        assert row["precision"] == (1.0 if row["clusters"] == 0 else 0.0)


def test_score_counts_points_and_objects_per_direction() -> None:
    cube = np.stack(np.meshgrid(*[np.linspace(0, 0.1, 6)] * 3), -1).reshape(-1, 3)
    truths = [TrueChange("a", "new", cube), TrueChange("b", "missing", cube + 1.0)]
    far = cube + 5.0
    out = score(Detections(new=[cube, far], missing=[cube]), truths)
    assert out["missed"] == 1 and out["wrong"] == 2        # the far cluster; cube ≠ missing b
    assert out["precision"] == pytest.approx(216 / (3 * 216))
    assert out["recall"] == pytest.approx(216 / 432)       # all of a, none of b
    empty = score(Detections(), [])
    assert (empty["precision"], empty["recall"], empty["wrong"]) == (1.0, 1.0, 0)
    nothing_found = score(Detections(), truths)
    assert nothing_found["recall"] == 0.0 and nothing_found["missed"] == 2
