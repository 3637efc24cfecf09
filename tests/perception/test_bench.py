"""The detection benchmark runs and reports its figures (app/perception/bench.py)."""

from __future__ import annotations

import io

from rich.console import Console

from app.perception.bench import bench_detection, markdown_rows
from tests.conftest import shared_data


def test_bench_detection_on_three_kitchen_frames() -> None:
    model = shared_data("real", "models", "yolox_nano.onnx")
    frames = sorted(shared_data("real", "rgbd_7scenes_redkitchen").glob("frame-*.color.jpg"))
    output = io.StringIO()
    figures = bench_detection(Console(file=output, width=100), model, frames[:3], repeats=1)
    assert figures["frames"] == 3 and figures["layout"] == "yolox"
    assert figures["pipeline_fps"] > 0 and figures["bare_fps"] > 0
    assert set(figures["stages_ms_per_frame"]) == {"decode JPEG", "letterbox", "inference",
                                                   "decode + NMS"}
    assert figures["detections"] > 0
    assert figures["met"] == (figures["overhead_pct"] <= 10)
    assert "pipeline overhead" in output.getvalue()
    rows = markdown_rows(figures)
    assert len(rows) == 3 and all(row.startswith("| ") for row in rows)
