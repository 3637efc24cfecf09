"""Lifting benchmark: 2D boxes lifted to 3D boxes per second (issue 3, goal >= 500/s).

Frames of known geometry are rendered once, untimed (``app.simulator.depth``: yawed
boxes on a floor, ray-cast with numpy, Kinect-like noise and missing readings, 16-bit
depth in millimetres, 640 × 480): each frame holds about ``boxes_per_frame`` boxes in
view, and its 2D boxes are the tight boxes of each box's visible pixels, as a detector
gives them. Then ``lift_frame`` is timed over all frames, for the default estimate (the
oriented box of the flood-filled points) and for seed 003's box alone; the best of
``repeats`` passes is reported (the machine is shared; the best pass is the least
disturbed one), with the median beside it.

Call ``bench_lifting(console)`` from ``app.bench``; ``python -m app.bench_lifting`` runs
it alone.
"""

from __future__ import annotations

import statistics
import sys
import time
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from app.domain.lifting import LiftParams, lift_frame
from app.domain.observations import Camera
from app.simulator.depth import kinect_noise, render_boxes, scene_boxes

GOAL_BOXES_PER_S = 500.0
CAMERA = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                depth_scale=1000.0, min_range=0.3, max_range=8.0)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    out = np.eye(4)
    out[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    out[:3, 3] = eye
    return out


def rendered_frames(
    n_frames: int, boxes_per_frame: int, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n_frames`` rendered frames: (2D boxes (K, 4), depth (480, 640) uint16 mm,
    camera2map (4, 4)), each with ``boxes_per_frame`` boxes in the scene, most in view."""
    rng = np.random.default_rng(seed)
    frames = []
    while len(frames) < n_frames:
        center, size, yaw = scene_boxes(rng, boxes_per_frame, area=1.4)
        bearing = rng.uniform(-np.pi, np.pi)
        eye = np.array([3.4 * np.cos(bearing), 3.4 * np.sin(bearing), rng.uniform(1.2, 1.7)])
        camera2map = _look_at(eye, np.array([0.0, 0.0, 0.2]))
        rendered = render_boxes(CAMERA, camera2map, center, size, yaw)
        boxes, _ = rendered.bboxes(len(center))
        if len(boxes):
            frames.append((boxes, kinect_noise(rendered.depth, rng), camera2map))
    return frames


def _time(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]], params: LiftParams,
          repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for boxes, depth, camera2map in frames:
            lift_frame(boxes, np.ones(len(boxes)), depth, CAMERA, camera2map, params)
        times.append(time.perf_counter() - start)
    return times


def bench_lifting(
    console: Console,
    *,
    n_frames: int = 30,
    boxes_per_frame: int = 10,
    repeats: int = 5,
    seed: int = 0,
) -> dict[str, Any]:
    """Lifted boxes per second on rendered frames; prints a table, returns the figures.

    The returned dict has ``frames``, ``boxes`` (2D boxes lifted per pass),
    ``boxes_per_frame``, per estimate (``oriented``, ``paper``) the best and median
    ``boxes_per_s`` and ``ms_per_box``, and ``goal_boxes_per_s`` / ``met`` for the
    default (oriented) estimate.
    """
    began = time.perf_counter()
    frames = rendered_frames(n_frames, boxes_per_frame, seed)
    n_boxes = sum(len(f[0]) for f in frames)
    render_s = time.perf_counter() - began
    console.print(
        f"[dim]· lifting: {len(frames)} rendered 640×480 frames ({render_s:.1f} s, untimed), "
        f"{n_boxes} 2D boxes ({n_boxes / len(frames):.1f} per frame), best of {repeats}[/]",
        highlight=False,
    )
    _time(frames[:2], LiftParams(), 1)  # warm-up
    out: dict[str, Any] = {
        "frames": len(frames), "boxes": n_boxes,
        "boxes_per_frame": round(n_boxes / len(frames), 2), "repeats": repeats,
    }
    table = Table(title="Lifting 2D boxes with depth (pure core)", show_edge=False,
                  header_style="bold")
    for column in ("estimate", "boxes/s (best)", "boxes/s (median)", "ms per box", "goal"):
        table.add_column(column, justify="right")
    for name, params in (("oriented", LiftParams()), ("paper", LiftParams(method="paper"))):
        times = _time(frames, params, repeats)
        best, median = min(times), statistics.median(times)
        out[name] = {
            "boxes_per_s": round(n_boxes / best, 1),
            "boxes_per_s_median": round(n_boxes / median, 1),
            "ms_per_box": round(1000.0 * best / n_boxes, 3),
        }
        table.add_row(
            "oriented box (default)" if name == "oriented" else "seed 003 box only",
            f"{n_boxes / best:,.0f}", f"{n_boxes / median:,.0f}",
            f"{1000.0 * best / n_boxes:.2f}",
            f"≥ {GOAL_BOXES_PER_S:.0f}/s" if name == "oriented" else "",
        )
    console.print(table)
    out["goal_boxes_per_s"] = GOAL_BOXES_PER_S
    out["met"] = out["oriented"]["boxes_per_s"] >= GOAL_BOXES_PER_S
    return out


if __name__ == "__main__":  # pragma: no cover
    figures = bench_lifting(Console(), repeats=3 if "--quick" in sys.argv else 5)
    print(figures)
