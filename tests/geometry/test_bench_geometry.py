"""The geometry benchmark runs small: every figure is there and plausible."""

from __future__ import annotations

import pytest

pytest.importorskip("tests.rendering")  # skips without a working open3d

import io

from rich.console import Console

from app.bench_geometry import (
    bench_geometry,
    bench_geometry_sweep,
    print_geometry,
    print_sweep,
    service_voxel,
)


def test_bench_geometry_runs_tiny() -> None:
    figure = bench_geometry(frames=10, voxel_size=0.03)
    for key in ("reconstruction_s", "registration_s", "compare_s", "total_s", "processed_s",
                "frames_per_s"):
        assert figure[key] > 0, key
    assert figure["processed_s"] == figure["reconstruction_s"] + figure["compare_s"]
    assert figure["total_s"] == figure["reconstruction_s"] + figure["registration_s"]
    compare = figure["compare"]
    assert {"registered", "compared", "new", "missing", "segments"} <= set(compare)
    parts = figure["compare_breakdown_s"]
    assert parts["register"] > 0 and parts["segments"] > 0
    assert abs(sum(parts.values()) - figure["compare_s"]) < 1e-9
    assert figure["points"] > 1_000 and figure["reference_points"] > 1_000
    assert figure["frames"] == figure["integrated_frames"] == 10
    assert figure["observed_cells"] > 0
    assert figure["mean_distance_m"] > 0 and figure["p95_distance_m"] >= figure["mean_distance_m"]
    assert figure["meets_goal"] is True
    out = io.StringIO()
    print_geometry(Console(file=out, width=200), figure)
    assert "processed_s" in out.getvalue() and "compare: new" in out.getvalue()


def test_bench_geometry_defaults_to_the_service_voxel() -> None:
    assert service_voxel() == 0.015
    figure = bench_geometry(frames=3)
    assert figure["voxel_size_m"] == 0.015 and figure["frame_stride"] == 1


def test_bench_geometry_sweep_runs_tiny() -> None:
    rows = bench_geometry_sweep(frames=20, voxel_sizes=(0.03,), strides=(1, 2))
    assert [(r["voxel_size_m"], r["frame_stride"]) for r in rows] == [(0.03, 1), (0.015, 2)]
    for row in rows:
        assert row["reconstruction_s"] > 0 and row["points"] > 0
        assert 0 < row["mean_distance_m"] < 0.05
    out = io.StringIO()
    print_sweep(Console(file=out, width=200), rows)
    assert "voxel size and frame stride (20 frames)" in out.getvalue()
