"""The geometry benchmark runs small: every figure is there and plausible."""

from __future__ import annotations

import pytest

pytest.importorskip("tests.rendering")  # skips without a working open3d

from app.bench_geometry import bench_geometry, bench_geometry_sweep


def test_bench_geometry_runs_tiny() -> None:
    figure = bench_geometry(frames=10, voxel_size=0.03)
    for key in ("reconstruction_s", "registration_s", "total_s", "frames_per_s"):
        assert figure[key] > 0, key
    assert figure["points"] > 1_000 and figure["reference_points"] > 1_000
    assert figure["frames"] == figure["integrated_frames"] == 10
    assert figure["observed_cells"] > 0
    assert figure["mean_distance_m"] > 0 and figure["p95_distance_m"] >= figure["mean_distance_m"]
    assert figure["meets_goal"] is True


def test_bench_geometry_sweep_runs_tiny() -> None:
    rows = bench_geometry_sweep(frames=20, voxel_sizes=(0.03,), strides=(1, 2))
    assert [(r["voxel_size_m"], r["frame_stride"]) for r in rows] == [(0.03, 1), (0.02, 2)]
    for row in rows:
        assert row["reconstruction_s"] > 0 and row["points"] > 0
        assert 0 < row["mean_distance_m"] < 0.05
