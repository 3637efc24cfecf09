"""Smoke test of ``objmap bench``: every benchmark runs at toy sizes and yields figures.

Not a timed test: it only checks that the figures exist and are positive.
"""

from __future__ import annotations

import io
import json

from rich.console import Console

from app.bench import Sizes, run_benchmarks

TINY = Sizes(
    ingest_objects=200, ingest_frames=100, ingest_repeats=1, raw_repeats=1,
    map_objects=(100,), map_frames=(50,), map_repeats=1,
    diff_objects=200, diff_sessions=5, diff_gaps=(1, 4), diff_requests=2,
    list_objects=300, list_requests=2, sim_days=2,
    lift_frames=2, lift_repeats=1, detect_frames=2, detect_repeats=1,
)


def test_every_benchmark_produces_positive_figures() -> None:
    out = io.StringIO()
    figures = run_benchmarks(Console(file=out, width=120), sizes=TINY)
    json.dumps(figures)  # the CLI writes them as JSON

    assert figures["machine"]["cores"] >= 1 and figures["machine"]["sqlite"]
    ingest = figures["ingest"]
    assert ingest["detections"] > 0
    assert ingest["http_det_per_s"] > 0 and ingest["raw_det_per_s"] > 0 and ingest["ratio"] > 0
    assert all(v >= 0 for v in ingest["breakdown_s"].values())
    assert ingest["breakdown_s"]["orjson.loads"] > 0

    (case,) = figures["map_update"]["cases"]
    assert case["objects"] >= 100 and case["detections"] > 0 and case["median_s"] > 0

    diff = figures["diff"]
    assert [p["gap"] for p in diff["pairs"]] == [1, 4]
    for pair in diff["pairs"]:
        for clock in ("client", "server", "service"):
            assert pair[clock]["p50_ms"] > 0 and pair[clock]["p95_ms"] >= pair[clock]["p50_ms"]
    assert diff["far"]["changes_median"] > 0

    objects = figures["objects"]
    assert objects["objects"] == 300
    assert objects["server"]["p50_ms"] > 0 and objects["client"]["p50_ms"] > 0

    processing = figures["processing"]
    assert processing["sessions"] > 0
    assert processing["sessions_per_s"] > 0 and processing["detections_per_s"] > 0

    lifting = figures["lifting"]
    assert lifting["boxes"] > 0 and lifting["oriented"]["boxes_per_s"] > 0
    assert "Lifting 2D boxes" in figures["markdown"]
    detection = figures["detection"]
    if "skipped" not in detection:  # needs the models of ../shared
        assert detection["pipeline_fps"] > 0 and detection["bare_fps"] > 0
        assert "Detection pipeline" in figures["markdown"]

    assert "| Benchmark | Measured | Goal | Met |" in figures["markdown"]
    assert "Diff far / adjacent p50" in out.getvalue()
