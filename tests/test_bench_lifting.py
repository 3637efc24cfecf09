"""The lifting benchmark runs and reports its figures (a smoke run on two frames)."""

from __future__ import annotations

import io

from rich.console import Console

from app.bench_lifting import GOAL_BOXES_PER_S, bench_lifting


def test_bench_lifting_reports_boxes_per_second() -> None:
    out = io.StringIO()
    figures = bench_lifting(Console(file=out, width=120), n_frames=2, repeats=1)
    assert figures["frames"] == 2
    assert figures["boxes"] >= 10
    for estimate in ("oriented", "paper"):
        assert figures[estimate]["boxes_per_s"] > 0
        assert figures[estimate]["ms_per_box"] > 0
    assert figures["goal_boxes_per_s"] == GOAL_BOXES_PER_S
    assert figures["met"] == (figures["oriented"]["boxes_per_s"] >= GOAL_BOXES_PER_S)
    assert "Lifting 2D boxes with depth" in out.getvalue()
