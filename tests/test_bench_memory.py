"""The bundle memory benchmark runs end to end on a small bundle and reports plausible
figures: a real ``objmap serve`` subprocess ingests a 20 MB RGB-D zip, its job succeeds
with the boxes lifted, and the server's RSS peaks are there by phase."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile
from pathlib import Path

import orjson
import pytest
from rich.console import Console

from app.bench_memory import GOAL_MB, bench_bundle_memory, main, print_figures, write_bundle

MB = 1024 * 1024


def test_write_bundle_reaches_its_size_with_distinct_frames(tmp_path: Path) -> None:
    path = tmp_path / "b.zip"
    written = write_bundle(path, 3 * MB)
    assert written["bytes"] == path.stat().st_size >= 3 * MB
    with zipfile.ZipFile(path) as z:
        doc = orjson.loads(z.read("manifest.json"))
        names = set(z.namelist())
        first, second = z.read("rgb/000000.jpg"), z.read("rgb/000001.jpg")
    assert len(doc["frames"]) == written["frames"] > 1
    assert sum(len(f["detections"]) for f in doc["frames"]) == written["detections"]
    assert all(f["rgb"] in names and f["depth"] in names for f in doc["frames"])
    assert all("bbox" in d and "box3d" not in d for f in doc["frames"] for d in f["detections"])
    assert first != second  # the blob store would share identical frames


def test_the_idle_server_loads_neither_onnxruntime_nor_open3d() -> None:
    """What ``objmap serve`` imports at start (the API and the in-process worker) leaves
    the detector's onnxruntime and the geometric step's open3d until they are used: about
    20 and 36 MB that a server without a model, or between RGB-D sessions, does not hold."""
    code = ("import sys, app.cli, app.api.app, app.worker; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('onnxruntime', 'open3d', 'dash', 'plotly')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == "[]", out


@pytest.mark.slow
def test_bench_bundle_memory_small(tmp_path: Path) -> None:
    figures = bench_bundle_memory(tmp_path, 20 * MB)
    assert figures["job_status"] == "succeeded", figures
    assert figures["bundle_bytes"] >= 20 * MB
    assert figures["frames"] > 10 and figures["detections"] >= figures["frames"]
    assert figures["lifted"] is not None and figures["lifted"] > figures["frames"] // 2
    assert figures["upload_s"] > 0 and figures["processing_s"] > 0
    assert 0 < figures["upload_body_s"] <= figures["upload_s"]
    peak = figures["peak_rss_mb"]
    assert 0 < figures["idle_rss_mb"] <= peak["overall"]
    for phase in ("upload_body", "upload_checks", "upload", "processing"):
        assert 0 < peak[phase] <= peak["overall"], figures
    assert peak["upload"] == max(peak["upload_body"], peak["upload_checks"])
    assert peak["overall"] < 4096  # a 20 MB bundle: nowhere near gigabytes
    assert figures["rss_samples"] > 0
    head_start = figures["worker_head_start_s"]
    # rounded to 10 ms: a worker that started a few ms before the 202 reads 0.0
    assert head_start is None or 0 <= head_start <= figures["upload_s"]
    assert figures["met"] == (peak["overall"] <= GOAL_MB)
    out = io.StringIO()
    print_figures(Console(file=out, width=120), figures)
    assert "peak RSS processing" in out.getvalue()


@pytest.mark.slow
def test_main_cleans_up_its_work_folder(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--size-mb", "2", "--work", str(tmp_path)]) == 0
    assert "peak RSS overall" in capsys.readouterr().out
    assert not (tmp_path / "bundle.zip").exists()
    assert not (tmp_path / "server" / "data").exists()
