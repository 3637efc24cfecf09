"""Peak memory of a real server ingesting a large RGB-D bundle (issue 3 item 8: ≤ 300 MB
for a 2 GB bundle).

1. A zip bundle of about ``target_bytes`` is written to disk: ``manifest.json`` and, per
   frame, a 640 × 480 RGB JPEG of noise (incompressible, unique per frame) and a 16-bit
   depth PNG, each with its 2D ``bbox`` detections. The depth images come from a small
   pool of rendered scenes (``app.bench_lifting.rendered_frames``: boxes on a floor,
   Kinect-like noise), each frame's copy with fresh ±2 mm noise so that no two files are
   alike (the blob store deduplicates) and the worker really lifts the boxes. Images are
   stored in the zip without recompression (already compressed, as ``zip -n`` does).
2. A real ``objmap serve`` subprocess (uvicorn, in-process worker, a fresh SQLite
   database and data directory under ``work``) receives the bundle streamed from the file
   by ``httpx`` (never read into memory), and its job is polled until it has finished.
3. A thread samples the server's ``VmRSS`` (``/proc/<pid>/status``) throughout, by phase:
   idle, upload body (the bytes arriving), upload checks (from the last byte sent to the
   202: bundle index, manifest, extraction, image checks, blob store, rows) and
   processing (202 to the job's end); ``VmHWM``, the kernel's own peak, is read at the
   end of each phase, so the phase peaks are exact, not only sampled. The in-process
   worker claims the job as soon as it is committed, before the 202 reaches the client:
   the samples from the job's ``started_at`` on count as processing (its first frame
   allocates the session's depth grids at once), so the upload checks' peak is then the
   sampled one (``worker_head_start_s`` says by how much the worker was early).

``python -m app.bench_memory --size-mb 2048 --work /tmp/x`` runs it and prints a table.
"""

from __future__ import annotations

import argparse
import io
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import TracebackType
from typing import Any

import httpx
import numpy as np
import orjson
from PIL import Image
from rich.console import Console
from rich.table import Table

from app.bench_lifting import CAMERA, rendered_frames
from app.domain.geometry import quaternions_from_rotations

GOAL_MB = 300.0
SITE = "bench-memory"
LABELS = ("chair", "tv", "potted plant", "couch", "dining table")
SCENES = 8
BOXES_PER_SCENE = 3
UPLOAD_CHUNK = 1 << 20
START_TIMEOUT_S = 60.0
MB = 1024 * 1024
STARTED = datetime(2026, 12, 13, 7, 30, tzinfo=UTC)
RFC3339 = "%Y-%m-%dT%H:%M:%SZ"
PHASES = ("idle", "upload_body", "upload_checks", "processing")


def _rgb_jpeg(rng: np.random.Generator) -> bytes:
    """A 640 × 480 JPEG of uniform noise: about 270 KB that no compressor can shrink."""
    pixels = rng.integers(0, 256, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, "JPEG", quality=90)
    return out.getvalue()


def _depth_png(depth: np.ndarray, rng: np.random.Generator) -> bytes:
    """``depth`` (uint16 mm) with fresh ±2 mm noise on its readings, as a 16-bit PNG."""
    jitter = rng.integers(-2, 3, depth.shape, dtype=np.int32)
    noisy = np.where(depth > 0, np.clip(depth.astype(np.int32) + jitter, 1, 65535), 0)
    out = io.BytesIO()
    Image.fromarray(noisy.astype(np.uint16)).save(out, "PNG", compress_level=1)
    return out.getvalue()


def _camera_doc() -> dict[str, Any]:
    c = CAMERA
    return {"width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx,
            "cy": c.cy, "depth_scale": c.depth_scale, "min_range": c.min_range,
            "max_range": c.max_range}


def write_bundle(path: Path, target_bytes: int, seed: int = 0) -> dict[str, int]:
    """Write a zip bundle of about ``target_bytes`` at ``path``; return its ``bytes``,
    ``frames`` and ``detections``. Frames are added until the archive reaches the target
    (at least one); memory stays at one frame's images plus the manifest."""
    rng = np.random.default_rng(seed)
    scenes = rendered_frames(SCENES, BOXES_PER_SCENE, seed)
    quaternions = quaternions_from_rotations(np.stack([s[2][:3, :3] for s in scenes]))
    frames: list[dict[str, Any]] = []
    detections = 0
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as raw, zipfile.ZipFile(raw, "w") as archive:
        while not frames or raw.tell() < target_bytes:
            i = len(frames)
            boxes, depth, camera2map = scenes[i % SCENES]
            rgb, dep = f"rgb/{i:06d}.jpg", f"depth/{i:06d}.png"
            archive.writestr(rgb, _rgb_jpeg(rng), zipfile.ZIP_STORED)
            archive.writestr(dep, _depth_png(depth, rng), zipfile.ZIP_STORED)
            frames.append({
                "t": round(0.5 * i, 3), "camera": "head",
                "pose": {"position": [round(float(x), 6) for x in camera2map[:3, 3]],
                         "orientation": [round(float(q), 9)
                                         for q in quaternions[i % SCENES]]},
                "rgb": rgb, "depth": dep,
                "detections": [
                    {"label": LABELS[k % len(LABELS)], "confidence": 0.9,
                     "bbox": [round(float(v), 1) for v in box]}
                    for k, box in enumerate(boxes)
                ],
            })
            detections += len(boxes)
        ended = STARTED + timedelta(seconds=frames[-1]["t"] + 1)
        manifest = {
            "format": "objmap.session/1", "name": "memory benchmark patrol",
            "robot": "bench", "started_at": STARTED.strftime(RFC3339),
            "ended_at": ended.strftime(RFC3339),
            "cameras": {"head": _camera_doc()},
            "frames": frames,
        }
        archive.writestr("manifest.json", orjson.dumps(manifest), zipfile.ZIP_DEFLATED)
    return {"bytes": path.stat().st_size, "frames": len(frames), "detections": detections}


def _status_kb(pid: int, field: str) -> int:
    """A ``/proc/<pid>/status`` figure in kB (``VmRSS``, ``VmHWM``), 0 once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0


class RssSampler:
    """Samples a process's ``VmRSS`` every ``interval_s`` in a thread, keeping the peak
    of the current phase; ``phase(name)`` also records ``VmHWM`` as the last one ends."""

    def __init__(self, pid: int, interval_s: float = 0.02) -> None:
        self.pid, self.interval_s = pid, interval_s
        self.current = PHASES[0]
        self.peak_kb: dict[str, int] = {}
        self.hwm_kb: dict[str, int] = {}
        self.samples = 0
        self.timeline: list[tuple[float, int]] = []  # (time.time(), VmRSS kB)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)

    def _sample(self) -> None:
        rss = _status_kb(self.pid, "VmRSS")
        with self._lock:
            self.samples += 1
            self.timeline.append((time.time(), rss))
            self.peak_kb[self.current] = max(self.peak_kb.get(self.current, 0), rss)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def phase(self, name: str) -> None:
        """End the current phase (a last sample, its ``VmHWM``) and start ``name``."""
        self._sample()
        with self._lock:
            self.hwm_kb[self.current] = _status_kb(self.pid, "VmHWM")
            self.current = name

    def peak_between(self, start: float, end: float) -> int:
        """The highest sampled ``VmRSS`` (kB) with ``start`` ≤ time.time() < ``end``."""
        with self._lock:
            return max((kb for t, kb in self.timeline if start <= t < end), default=0)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    """``objmap serve`` in a subprocess on 127.0.0.1 with its in-process worker, a fresh
    data directory and SQLite database under ``root``, its log in ``root/server.log``."""

    def __init__(self, root: Path, env: dict[str, str] | None = None) -> None:
        self.root = root
        self.token = secrets.token_urlsafe(24)
        self.port = _free_port()
        self.extra_env = env or {}
        self.log_path = root / "server.log"
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def log_tail(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:] if self.log_path.exists() else ""

    def __enter__(self) -> ServeProcess:
        self.root.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
        env.update({
            "OBJMAP_DATA_DIR": str(self.root / "data"),
            "OBJMAP_DATABASE_URL": f"sqlite:///{self.root / 'objmap.db'}",
            "OBJMAP_ADMIN_TOKEN": self.token,
            "OBJMAP_WORKER_POLL_SECONDS": "0.1",
            "PYTHONUNBUFFERED": "1",
            **self.extra_env,
        })
        objmap = Path(sys.executable).with_name("objmap")
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                [str(objmap), "serve", "--host", "127.0.0.1", "--port", str(self.port)],
                env=env, cwd=self.root, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        try:
            self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> None:
        assert self.proc is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"objmap serve exited with {self.proc.returncode}:\n"
                                   f"{self.log_tail()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"objmap serve not up after {START_TIMEOUT_S} s:\n"
                                   f"{self.log_tail()}")
            time.sleep(0.1)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=30)


def _chunks(path: Path) -> Iterator[bytes]:
    """The file in ``UPLOAD_CHUNK`` pieces, read as they are sent."""
    with path.open("rb") as handle:
        while chunk := handle.read(UPLOAD_CHUNK):
            yield chunk


def _mb(kb: int) -> float:
    return round(kb / 1024.0, 1)


def bench_bundle_memory(
    work: Path, target_bytes: int = 2 * 1024**3, *, seed: int = 0,
    sample_s: float = 0.02, timeout_s: float = 3600.0, goal_mb: float = GOAL_MB,
) -> dict[str, Any]:
    """Write a bundle of about ``target_bytes`` under ``work``, ingest it into a fresh
    ``objmap serve`` and return the server's peak RSS by phase with the timings.

    Keys: ``bundle_bytes``, ``bundle_mb``, ``frames``, ``detections``, ``write_s``,
    ``upload_s`` (request start to the 202), ``upload_body_s`` (to the last byte sent),
    ``processing_s`` (202 to the job's end), ``job_status``, ``job_error``, ``lifted``,
    ``idle_rss_mb``, ``peak_rss_mb`` (``upload``, ``upload_body``, ``upload_checks``,
    ``processing``, ``overall``: the final ``VmHWM``), ``end_rss_mb``, ``rss_samples``,
    ``worker_head_start_s`` (how long before the 202 the worker started the job, or
    None), ``goal_mb`` and ``met`` (overall peak ≤ goal).
    """
    work.mkdir(parents=True, exist_ok=True)
    bundle = work / "bundle.zip"
    began = time.perf_counter()
    written = write_bundle(bundle, target_bytes, seed)
    write_s = time.perf_counter() - began
    limit = str(max(written["bytes"] + MB, 2 * 1024**3))
    env = {"OBJMAP_MAX_UPLOAD_BYTES": limit,
           "OBJMAP_MAX_UNPACKED_BYTES": str(max(int(limit) * 2, 8 * 1024**3))}
    with ServeProcess(work / "server", env) as server, \
            httpx.Client(base_url=server.url, timeout=httpx.Timeout(600.0),
                         headers={"Authorization": f"Bearer {server.token}"}) as client, \
            RssSampler(server.pid, sample_s) as rss:
        response = client.put(f"/api/v1/sites/{SITE}", json={"name": "memory benchmark"})
        if response.status_code not in (200, 201):
            raise RuntimeError(f"PUT site: {response.status_code} {response.text[:300]}")
        time.sleep(0.5)  # the idle figure: after start-up and one request
        rss.phase("upload_body")
        body_s = float("nan")

        checks_wall = float("nan")

        def body() -> Iterator[bytes]:
            nonlocal body_s, checks_wall
            yield from _chunks(bundle)
            body_s = time.perf_counter() - started
            checks_wall = time.time()
            rss.phase("upload_checks")

        started = time.perf_counter()
        response = client.post(
            f"/api/v1/sites/{SITE}/sessions", content=body(),
            headers={"Content-Type": "application/zip",
                     "Content-Length": str(written["bytes"])},
        )
        upload_s = time.perf_counter() - started
        response_wall = time.time()
        if response.status_code != 202:
            raise RuntimeError(f"upload: {response.status_code} {response.text[:500]}\n"
                               f"{server.log_tail()}")
        rss.phase("processing")
        job_id = response.json()["job"]["id"]
        deadline = time.monotonic() + timeout_s
        while True:
            job = client.get(f"/api/v1/jobs/{job_id}").json()
            if job["status"] in ("succeeded", "failed"):
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"job {job_id} still {job['status']} after {timeout_s} s")
            time.sleep(0.2)
        processing_s = time.perf_counter() - started - upload_s
        rss.phase("done")
        end_rss = _status_kb(server.pid, "VmRSS")
    peaks = {p: max(rss.peak_kb.get(p, 0), _phase_hwm(rss, p)) for p in PHASES}
    worker_wall = _started_wall(job)
    head_start = None
    if worker_wall is not None and checks_wall < worker_wall < response_wall:
        head_start = round(response_wall - worker_wall, 2)
        peaks["processing"] = max(peaks["processing"],
                                  rss.peak_between(worker_wall, response_wall))
        peaks["upload_checks"] = rss.peak_between(checks_wall, worker_wall) or peaks[
            "upload_checks"]
    overall = max([rss.hwm_kb.get("processing", 0), *peaks.values()])
    peak_mb = {
        "upload_body": _mb(peaks["upload_body"]),
        "upload_checks": _mb(peaks["upload_checks"]),
        "upload": _mb(max(peaks["upload_body"], peaks["upload_checks"])),
        "processing": _mb(peaks["processing"]),
        "overall": _mb(overall),
    }
    result = job.get("result") or {}
    return {
        "bundle_bytes": written["bytes"], "bundle_mb": round(written["bytes"] / MB, 1),
        "frames": written["frames"], "detections": written["detections"],
        "write_s": round(write_s, 1), "upload_s": round(upload_s, 2),
        "upload_body_s": round(body_s, 2), "processing_s": round(processing_s, 2),
        "job_status": job["status"], "job_error": job.get("error"),
        "lifted": _lifted(result),
        "idle_rss_mb": _mb(peaks["idle"]), "peak_rss_mb": peak_mb,
        "end_rss_mb": _mb(end_rss), "rss_samples": rss.samples,
        "worker_head_start_s": head_start,
        "goal_mb": goal_mb, "met": peak_mb["overall"] <= goal_mb,
    }


def _started_wall(job: dict[str, Any]) -> float | None:
    """The job's ``started_at`` as a ``time.time()`` value (naive times are UTC)."""
    text = job.get("started_at")
    if not text:
        return None
    moment = datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


def _phase_hwm(rss: RssSampler, phase: str) -> int:
    """The phase's exact peak when ``VmHWM`` rose during it (a new high-water mark is the
    phase's own), else 0: the high-water mark was set earlier and says nothing of it."""
    order = list(PHASES)
    here = rss.hwm_kb.get(phase, 0)
    i = order.index(phase)
    before = rss.hwm_kb.get(order[i - 1], 0) if i else 0
    return here if here > before else 0


def _lifted(result: dict[str, Any]) -> int | None:
    """The perceive step's count of lifted boxes (the job result's ``perception``: one
    summary per session perceived), or None when the job perceived nothing."""
    perceived = result.get("perception")
    if not isinstance(perceived, dict) or not perceived:
        return None
    return sum(int(summary.get("lifted", 0)) for summary in perceived.values())


def print_figures(console: Console, figures: dict[str, Any]) -> None:
    """The figures as a rich table."""
    table = Table(title="Server memory ingesting a bundle (objmap serve, SQLite)",
                  show_edge=False, header_style="bold")
    table.add_column("figure")
    table.add_column("value", justify="right")
    peak = figures["peak_rss_mb"]
    rows = [
        ("bundle", f"{figures['bundle_mb']:,.1f} MB ({figures['bundle_bytes']:,} bytes)"),
        ("frames / 2D detections", f"{figures['frames']:,} / {figures['detections']:,}"),
        ("upload (request to 202)", f"{figures['upload_s']:.1f} s"),
        ("  of which body sent", f"{figures['upload_body_s']:.1f} s"),
        ("processing (202 to job end)", f"{figures['processing_s']:.1f} s"),
        ("job", f"{figures['job_status']}" + (f" ({figures['job_error']})"
                                              if figures["job_error"] else "")),
        ("2D boxes lifted by the worker", f"{figures['lifted']}"),
        ("RSS idle", f"{figures['idle_rss_mb']:.1f} MB"),
        ("peak RSS upload: body", f"{peak['upload_body']:.1f} MB"),
        ("peak RSS upload: checks and store", f"{peak['upload_checks']:.1f} MB"),
        ("worker started before the 202", "no" if figures["worker_head_start_s"] is None
         else f"{figures['worker_head_start_s']:.2f} s (its samples count as processing)"),
        ("peak RSS processing", f"{peak['processing']:.1f} MB"),
        ("peak RSS overall (VmHWM)", f"{peak['overall']:.1f} MB"),
        ("RSS after the job", f"{figures['end_rss_mb']:.1f} MB"),
        (f"goal ≤ {figures['goal_mb']:.0f} MB", "met" if figures["met"] else "NOT met"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    """``python -m app.bench_memory``: run the benchmark, print the table and the dict."""
    parser = argparse.ArgumentParser(prog="python -m app.bench_memory",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--size-mb", type=float, default=2048.0,
                        help="bundle size to write, in MiB (default 2048)")
    parser.add_argument("--work", type=Path, required=True,
                        help="folder for the bundle and the server's data (needs about "
                             "three times the bundle size free)")
    parser.add_argument("--keep", action="store_true",
                        help="keep the bundle and the server's data afterwards")
    args = parser.parse_args(argv)
    console = Console()
    try:
        figures = bench_bundle_memory(args.work, int(args.size_mb * MB))
    finally:
        if not args.keep:
            (args.work / "bundle.zip").unlink(missing_ok=True)
            shutil.rmtree(args.work / "server" / "data", ignore_errors=True)
    print_figures(console, figures)
    console.print(figures, highlight=False)
    return 0 if figures["job_status"] == "succeeded" else 1


if __name__ == "__main__":
    sys.exit(main())
