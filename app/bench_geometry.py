"""Geometry benchmark (issue 4 item 8): a patrol of a 5 m × 5 m room reconstructed,
registered and compared, goal ≤ 30 s for 300 frames of 640 × 480 on 2 cores.

The room (``app.geometry.room.default_room``: walls, floor, two tables, boxes) is
ray-cast with open3d, Kinect-like noise is added (``app.simulator.depth.kinect_noise``),
and the frames stream into ``reconstruct`` one at a time; rendering and noise happen
inside the frame generator, whose time is measured and subtracted, so only
reconstruction is timed. The session's reported poses carry a known drift (3 cm, 1°)
that ``register`` against a second patrol (started elsewhere on the loop) must undo.
Accuracy is the distance of the corrected session's points to the true surfaces.
"compare" is the worker's whole per-session step after reconstruction,
``session_changes(session, reference)`` (its own registration, segments, the change
test), and "processed" is reconstruction + compare: what the worker spends on a
session, the figure held against the goal. The room does not change between the two
patrols, so every new or missing cluster the compare step reports is a false one.

``python -m app.bench_geometry`` prints the 300-frame figure and the voxel-size /
frame-stride sweep at the service's defaults (``Settings().geometry_voxel_size``,
1.5 cm, stride 1). Measured on the shared 2-core machine with other tests running (load
2.0 → 3.4): 300 frames at 1.5 cm reconstruct in 14.8 s (20 frames/s) and compare in
16.4 s (``find_changes`` 10.5 s, ``segments`` 5.1 s, registration 0.3 s), processed
31.2 s (goal missed; 34.9 s in a run at load 5); mean error 2.8 mm (95 %: 6.2 mm), no
false new or missing cluster. Sweep over 100 frames: 1 cm 11.4 s, 1.5 cm 5.7 s, 2 cm
4.5 s, 3 cm 3.3 s; stride 2 and 3 at 1.5 cm 3.7 s and 2.8 s; mean error 2.8–4.4 mm.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from app.geometry.reconstruction import DepthFrame, ReconstructionParams, reconstruct
from app.geometry.registration import rotation_angle, transformed
from app.geometry.room import CAMERA, Room, default_room, patrol_poses, render_depth
from app.simulator.depth import kinect_noise

GOAL_SECONDS = 30.0
GOAL_FRAMES = 300
DRIFT_TRANSLATION = np.array([0.03, -0.02, 0.0])
DRIFT_YAW = np.deg2rad(1.0)
# the parts of ``session_changes`` timed in the compare breakdown (those it still has)
COMPARE_PARTS = ("register", "transformed", "segments", "find_changes", "clear_share")


def _drift() -> NDArray[np.float64]:
    """The session's pose error: reported = drift @ true."""
    c, s = np.cos(DRIFT_YAW), np.sin(DRIFT_YAW)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = DRIFT_TRANSLATION
    return out


class _Patrol:
    """Frames of a patrol rendered on demand; ``seconds`` is the time spent rendering."""

    def __init__(self, room: Room, scene: Any, n: int, *, phase: float, seed: int,
                 reported: NDArray[np.float64] | None = None) -> None:
        self.room, self.scene, self.n, self.phase = room, scene, n, phase
        self.rng = np.random.default_rng(seed)
        self.reported = np.eye(4) if reported is None else reported
        self.seconds = 0.0

    def __iter__(self) -> Iterator[DepthFrame]:
        for pose in patrol_poses(self.n, self.room, phase=self.phase):
            start = time.perf_counter()
            depth = kinect_noise(render_depth(self.scene, CAMERA, pose), self.rng)
            frame = DepthFrame(depth.astype(np.float32) / CAMERA.depth_scale, CAMERA.fx,
                               CAMERA.fy, CAMERA.cx, CAMERA.cy, self.reported @ pose)
            self.seconds += time.perf_counter() - start
            yield frame


@contextlib.contextmanager
def _parts_timed(module: Any, names: tuple[str, ...]) -> Iterator[dict[str, float]]:
    """Wrap ``module``'s functions ``names`` (those it has) so that the yielded dict sums
    each one's seconds; undone after."""
    seconds: dict[str, float] = {}
    originals = {name: getattr(module, name) for name in names if hasattr(module, name)}

    def timed(name: str, original: Any) -> Any:
        @functools.wraps(original)
        def call(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - start
        return call

    for name, original in originals.items():
        setattr(module, name, timed(name, original))
    try:
        yield seconds
    finally:
        for name, original in originals.items():
            setattr(module, name, original)


def _timed_reconstruct(patrol: _Patrol, params: ReconstructionParams) -> tuple[Any, float]:
    start = time.perf_counter()
    rec = reconstruct(iter(patrol), params, total=patrol.n)
    return rec, time.perf_counter() - start - patrol.seconds


def service_voxel() -> float:
    """The service's TSDF voxel size (``OBJMAP_GEOMETRY_VOXEL_SIZE``, default 1.5 cm)."""
    from app.settings import Settings

    return float(Settings().geometry_voxel_size)


def _accuracy(distance: NDArray[np.float64]) -> dict[str, float]:
    """Mean and 95th percentile distance to the true surfaces (NaN without points)."""
    if not distance.size:
        return {"mean_distance_m": float("nan"), "p95_distance_m": float("nan")}
    return {"mean_distance_m": float(distance.mean()),
            "p95_distance_m": float(np.percentile(distance, 95))}


def bench_geometry(frames: int = GOAL_FRAMES, voxel_size: float | None = None,
                   frame_stride: int = 1) -> dict[str, Any]:
    """Reconstruct a ``frames``-frame patrol of the room, register it to a second patrol
    and run the worker's compare step on the pair: seconds (rendering excluded), points,
    frames per second, the registration's residual error, the accuracy of the corrected
    points (metres), the compare step's summary (``compare``) and where its time went
    (``compare_breakdown_s``: ``COMPARE_PARTS`` and ``other``). ``voxel_size`` defaults
    to the service's; ``meets_goal`` is ``processed_s`` ≤ 30 s (True below 300 frames)."""
    from app.geometry import session_changes as step

    voxel_size = service_voxel() if voxel_size is None else voxel_size
    room = default_room()
    scene = room.scene()
    params = ReconstructionParams(voxel_size=voxel_size, frame_stride=frame_stride)
    drift = _drift()
    session, seconds = _timed_reconstruct(
        _Patrol(room, scene, frames, phase=0.0, seed=1, reported=drift), params)
    reference, reference_seconds = _timed_reconstruct(
        _Patrol(room, scene, frames, phase=np.pi / 3, seed=2), params)
    with _parts_timed(step, COMPARE_PARTS) as parts:
        start = time.perf_counter()
        changes = step.session_changes(session, reference,
                                       params=step.StepParams(voxel=voxel_size))
        compare_seconds = time.perf_counter() - start
    breakdown = {name: parts.get(name, 0.0) for name in COMPARE_PARTS}
    breakdown["other"] = compare_seconds - sum(breakdown.values())
    registration_seconds = breakdown["register"]  # the compare step's own registration
    residual = changes.transform @ drift
    distance = room.distance(scene, transformed(session, changes.transform).points)
    processed = seconds + compare_seconds
    return {
        "frames": frames,
        "integrated_frames": session.frames,
        "voxel_size_m": voxel_size,
        "frame_stride": frame_stride,
        "reconstruction_s": seconds,
        "reference_reconstruction_s": reference_seconds,
        "registration_s": registration_seconds,
        "compare_s": compare_seconds,
        "total_s": seconds + registration_seconds,
        "processed_s": processed,
        "frames_per_s": frames / seconds,
        "points": len(session),
        "reference_points": len(reference),
        "observed_cells": int(session.observed.size),
        "registration_ok": changes.registered,
        "registration_fitness": changes.fitness,
        "registration_error_m": float(np.linalg.norm(residual[:3, 3])),
        "registration_error_deg": float(np.degrees(rotation_angle(residual))),
        **_accuracy(distance),
        "compare": changes.summary(),
        "compare_breakdown_s": breakdown,
        "goal_s": GOAL_SECONDS,
        "meets_goal": frames < GOAL_FRAMES or processed <= GOAL_SECONDS,
    }


def bench_geometry_sweep(frames: int = 100,
                         voxel_sizes: tuple[float, ...] = (0.01, 0.015, 0.02, 0.03),
                         strides: tuple[int, ...] = (1, 2, 3),
                         stride_voxel: float | None = None) -> list[dict[str, float | int]]:
    """Reconstruction time and accuracy for each voxel size (at stride 1) and each frame
    stride (at ``stride_voxel``, default the service's voxel): one row per setting, the
    same noisy frames (rendered once, untimed)."""
    stride_voxel = service_voxel() if stride_voxel is None else stride_voxel
    room = default_room()
    scene = room.scene()
    patrol = list(_Patrol(room, scene, frames, phase=0.0, seed=1))
    settings = [(v, 1) for v in voxel_sizes] + [(stride_voxel, s) for s in strides if s != 1]
    rows: list[dict[str, float | int]] = []
    for voxel, stride in settings:
        start = time.perf_counter()
        rec = reconstruct(patrol, ReconstructionParams(voxel_size=voxel, frame_stride=stride))
        seconds = time.perf_counter() - start
        distance = room.distance(scene, rec.points)
        rows.append({
            "voxel_size_m": voxel, "frame_stride": stride, "frames": frames,
            "reconstruction_s": seconds, "frames_per_s": frames / seconds,
            "points": len(rec), **_accuracy(distance),
        })
    return rows


def _cell(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def print_geometry(console: Console, figure: dict[str, Any]) -> None:
    """The patrol's figures as a rich table."""
    table = Table(title=f"geometry: {figure['frames']}-frame patrol of a 5 m room at "
                        f"{figure['voxel_size_m'] * 100:g} cm, stride {figure['frame_stride']} "
                        f"(goal: processed ≤ {GOAL_SECONDS:.0f} s for {GOAL_FRAMES} frames)",
                  show_edge=False, header_style="bold")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in figure.items():
        if key not in ("compare", "compare_breakdown_s"):
            table.add_row(key, _cell(value))
    for key, value in figure["compare"].items():
        table.add_row(f"compare: {key}", _cell(value))
    for key, value in figure["compare_breakdown_s"].items():
        table.add_row(f"compare time: {key} (s)", _cell(value))
    console.print(table)


def print_sweep(console: Console, rows: list[dict[str, float | int]]) -> None:
    """The voxel-size / frame-stride sweep as a rich table."""
    if not rows:
        return
    sweep = Table(title=f"geometry: voxel size and frame stride ({rows[0]['frames']} frames)",
                  show_edge=False, header_style="bold")
    for key in rows[0]:
        sweep.add_column(key, justify="right")
    for row in rows:
        sweep.add_row(*(_cell(v) for v in row.values()))
    console.print(sweep)


def main(console: Console | None = None) -> None:
    """Print the 300-frame figure and the sweep."""
    console = console or Console()
    print_geometry(console, bench_geometry())
    print_sweep(console, bench_geometry_sweep())


if __name__ == "__main__":
    main()
    sys.exit(0)
