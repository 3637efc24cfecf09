"""Smoke test of ``objmap bench``: every benchmark runs at toy sizes and yields figures.

Not a timed test: it only checks that the figures exist and are positive. The memory
step runs its 20 MB bundle through a real ``objmap serve`` subprocess.
"""

from __future__ import annotations

import io
import json
from typing import Any

import pytest
from rich.console import Console
from typer.testing import CliRunner

from app import bench
from app.bench import FULL, QUICK, Sizes, run_benchmarks
from app.cli import cli

TINY = Sizes(
    ingest_objects=200, ingest_frames=100, ingest_repeats=1, raw_repeats=1,
    map_objects=(100,), map_frames=(50,), map_repeats=1,
    diff_objects=200, diff_sessions=5, diff_gaps=(1, 4), diff_requests=2,
    list_objects=300, list_requests=2, sim_days=2,
    lift_frames=2, lift_repeats=1, detect_frames=2, detect_repeats=1,
    geometry_frames=20, geometry_sweep_frames=10, memory_bytes=20 * 1024**2,
    memory_on_request=False,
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

    geometry = figures["geometry"]
    if "skipped" not in geometry:  # needs open3d
        assert geometry["frames"] == 20 and geometry["voxel_size_m"] == 0.015
        assert geometry["processed_s"] == geometry["reconstruction_s"] + geometry["compare_s"]
        assert geometry["compare_s"] > 0 and "registered" in geometry["compare"]
        assert geometry["points"] > 0 and geometry["mean_distance_m"] > 0
        assert [r["frames"] for r in geometry["sweep"]] == [10] * 6
        assert "Geometry, 5 m room, 20 rendered" in figures["markdown"]
        assert figures["markdown"].count("| Geometry sweep, 10 frames") == 6

    memory = figures["memory"]
    assert memory["job_status"] == "succeeded", memory
    assert memory["bundle_bytes"] >= 20 * 1024**2 and memory["peak_rss_mb"]["overall"] > 0
    assert "Server peak memory (VmHWM)" in figures["markdown"]

    assert "| Benchmark | Measured | Goal | Met |" in figures["markdown"]
    assert "Diff far / adjacent p50" in out.getvalue()


def test_presets_size_the_geometry_and_memory_steps() -> None:
    assert (FULL.geometry_frames, QUICK.geometry_frames) == (300, 20)
    assert FULL.geometry_sweep_frames > 0 and QUICK.geometry_sweep_frames == 0
    assert FULL.memory_bytes == 2 * 1024**3 and FULL.memory_on_request
    assert QUICK.memory_bytes == 20 * 1024**2 and not QUICK.memory_on_request


def test_memory_step_waits_to_be_asked_in_the_full_run() -> None:
    out = io.StringIO()
    figures = run_benchmarks(Console(file=out, width=120), sizes=FULL, only=("memory",))
    assert figures["memory"]["skipped"]
    assert "objmap bench --memory" in out.getvalue()
    assert "| Server peak memory, 2,048 MiB RGB-D bundle | not run" in figures["markdown"]


def test_bench_command_passes_memory_flag(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[dict[str, Any]] = []

    def fake(console: Console, **kwargs: Any) -> dict[str, Any]:
        calls.append(kwargs)
        return {}

    monkeypatch.setattr(bench, "run_benchmarks", fake)
    runner = CliRunner()
    assert runner.invoke(cli, ["bench", "--memory"]).exit_code == 0
    assert runner.invoke(cli, ["bench", "--quick"]).exit_code == 0
    assert calls == [{"quick": False, "memory": True}, {"quick": True, "memory": False}]
