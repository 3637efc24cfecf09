"""Detection benchmark: frames/s of the whole pipeline against bare onnxruntime inference.

The pipeline is ``Detector.iter_detect`` over the frames' JPEG bytes (already in memory):
decoding, letterboxing, inference, decoding of the outputs, class-wise NMS, boxes back
to the image. The bare figure is ``session.run`` alone, same session, on the same input
tensors, preprocessed beforehand. The two are timed in alternating passes over all
frames (``repeats`` of each), and compared by their median passes, so that the load of a
shared machine hits both alike; so are their best passes (the least disturbed), and the
CPU time of each pass (every thread of the process), which the load of other processes
moves less. A serial pass then
times each stage on its own: their sum over inference is the overhead the pipeline would
have without its helper thread.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from app.perception.detector import Batch, Detector

GOAL_OVERHEAD_PCT = 10.0


def _passes(actions: dict[str, Callable[[], object]], repeats: int
            ) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall seconds and CPU seconds (all threads of the process) of each action,
    ``repeats`` times, alternating which goes first."""
    wall: dict[str, list[float]] = {name: [] for name in actions}
    cpu: dict[str, list[float]] = {name: [] for name in actions}
    names = list(actions)
    for repeat in range(repeats):
        for name in names if repeat % 2 == 0 else reversed(names):
            began, began_cpu = time.perf_counter(), time.process_time()
            actions[name]()
            wall[name].append(time.perf_counter() - began)
            cpu[name].append(time.process_time() - began_cpu)
    return wall, cpu


def _stages(detector: Detector, files: Sequence[bytes]) -> dict[str, float]:
    """Milliseconds per frame of each stage, one frame at a time, nothing overlapped."""
    totals = dict.fromkeys(("decode JPEG", "letterbox", "inference", "decode + NMS"), 0.0)
    buffer = detector.input_buffer()
    for data in files:
        t0 = time.perf_counter()
        image = detector.read_image(data)
        t1 = time.perf_counter()
        batch = detector.preprocess([image], buffer)
        t2 = time.perf_counter()
        output = detector.infer(batch)
        t3 = time.perf_counter()
        detector.postprocess(output, batch.placements)
        t4 = time.perf_counter()
        for name, seconds in zip(totals, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            totals[name] += seconds
    return {name: round(total / len(files) * 1000, 3) for name, total in totals.items()}


def bench_detection(console: Console, model_path: str | Path, frames: Sequence[str | Path], *,
                    threads: int = 1, batch_size: int = 8, repeats: int = 5) -> dict[str, Any]:
    """Frames/s of the detection pipeline and of bare inference on ``frames`` (image files),
    the pipeline's overhead in %, and the per-stage times; prints a table."""
    if not frames:
        raise ValueError("bench_detection needs at least one frame")
    files = [Path(frame).read_bytes() for frame in frames]
    detector = Detector(model_path, threads=threads, batch_size=batch_size)
    batches: list[Batch] = [
        detector.preprocess([detector.read_image(data)
                             for data in files[i:i + detector.batch_size]])
        for i in range(0, len(files), detector.batch_size)]
    run, feed = detector.session.run, detector.input_name
    outputs = [detector.output_name]

    def bare() -> None:
        for batch in batches:
            run(outputs, {feed: batch.tensor})

    detections = 0

    def pipeline() -> None:
        nonlocal detections
        detections = sum(len(found) for found in detector.iter_detect(files))

    bare()  # warm-up: first runs allocate onnxruntime's buffers
    pipeline()
    times, cpu = _passes({"bare": bare, "pipeline": pipeline}, repeats)
    bare_s = statistics.median(times["bare"])
    pipeline_s = statistics.median(times["pipeline"])
    overhead = (pipeline_s / bare_s - 1) * 100
    cpu_overhead = (statistics.median(cpu["pipeline"]) / statistics.median(cpu["bare"]) - 1
                    ) * 100
    # the least disturbed pass of each (timeit's estimator): on a loaded machine, the one
    # where the helper thread found a free core
    best_overhead = (min(times["pipeline"]) / min(times["bare"]) - 1) * 100
    stages = _stages(detector, files)
    serial_extra = sum(ms for name, ms in stages.items() if name != "inference")
    out: dict[str, Any] = {
        "model": Path(model_path).name,
        "layout": detector.layout.value,
        "input": f"{detector.input_hw[0]}x{detector.input_hw[1]}",
        "frames": len(files),
        "threads": threads,
        "batch": detector.fixed_batch or detector.batch_size,
        "batch_dynamic": detector.fixed_batch is None,
        "repeats": repeats,
        "bare_fps": round(len(files) / bare_s, 2),
        "pipeline_fps": round(len(files) / pipeline_s, 2),
        "overhead_pct": round(overhead, 1),
        "goal_overhead_pct": GOAL_OVERHEAD_PCT,
        "met": overhead <= GOAL_OVERHEAD_PCT,
        "cpu_overhead_pct": round(cpu_overhead, 1),
        "best_pass_overhead_pct": round(best_overhead, 1),
        "passes_s": {name: [round(t, 3) for t in values] for name, values in times.items()},
        "cpu_passes_s": {name: [round(t, 3) for t in values] for name, values in cpu.items()},
        "stages_ms_per_frame": stages,
        "serial_overhead_pct": round(serial_extra / stages["inference"] * 100, 1),
        "detections": detections,
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    table = Table(title=f"Detection ({out['model']}, {out['layout']}, {out['input']}, "
                        f"{threads} thread(s), {len(files)} frames)",
                  show_edge=False, header_style="bold")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("pipeline (JPEG → detections)", f"{out['pipeline_fps']:.1f} frames/s")
    table.add_row("bare session.run, same tensors", f"{out['bare_fps']:.1f} frames/s")
    table.add_row("pipeline overhead", f"{out['overhead_pct']:.1f} % (goal ≤ "
                                       f"{GOAL_OVERHEAD_PCT:.0f} %)")
    for name, ms in stages.items():
        table.add_row(f"  {name}, serial", f"{ms:.2f} ms/frame")
    table.add_row("overhead if nothing overlapped", f"{out['serial_overhead_pct']:.1f} %")
    table.add_row("overhead, best pass of each", f"{out['best_pass_overhead_pct']:.1f} %")
    table.add_row("CPU time overhead (all threads)", f"{out['cpu_overhead_pct']:.1f} %")
    console.print(table)
    return out


def markdown_rows(figures: dict[str, Any]) -> list[str]:
    """README table rows (| benchmark | measured | goal | met |) of ``bench_detection``."""
    f = figures
    met = "yes" if f["met"] else "**no**"
    return [
        f"| Detection pipeline, {f['model']} ({f['input']}, {f['threads']} thread(s)), "
        f"{f['frames']} kitchen JPEGs → detections | {f['pipeline_fps']:.1f} frames/s | | |",
        f"| Bare `session.run`, same tensors | {f['bare_fps']:.1f} frames/s | | |",
        f"| Detection pipeline overhead over bare inference, median pass | "
        f"{f['overhead_pct']:.1f} % (best passes {f['best_pass_overhead_pct']:.0f} %, "
        f"CPU time {f['cpu_overhead_pct']:.0f} %, not overlapped "
        f"{f['serial_overhead_pct']:.0f} %) | "
        f"≤ {f['goal_overhead_pct']:.0f} % | {met} |",
    ]
