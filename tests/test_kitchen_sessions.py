"""The real 7-Scenes kitchen (../shared/data/real, tests only) as two RGB-D bundles, its
even and its odd frames: nothing in it changes, so the diff between them is empty, with
the given YOLOX-nano 2D boxes and with server-side detection."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from scipy.spatial.transform import Rotation

from tests.conftest import ADMIN_HEADERS, migrated_database, serve, shared_data, wait_for_job
from tests.kitchen import world2map

CAMERA = {"width": 640, "height": 480, "fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0,
          "depth_scale": 1000.0, "min_range": 0.3, "max_range": 4.0}


DepthEdit = Callable[[np.ndarray, np.ndarray], np.ndarray]


def png16(depth: np.ndarray) -> bytes:
    """A 16-bit single-channel PNG of ``depth`` (uint16)."""
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(depth, np.uint16)).save(buffer, format="PNG")
    return buffer.getvalue()


def kitchen_bundle(root: Path, parity: int, hour: int, detect: bool,
                   edit_depth: DepthEdit | None = None) -> bytes:
    """A bundle of the frames of ``parity`` (0 even, 1 odd); with ``detect``, frames send
    rgb and ask the server to detect, else they carry the given 2D boxes. ``edit_depth``
    (depth uint16 mm, camera2map) -> depth changes each depth image (an inserted object)."""
    given = json.loads((root / "detections_yolox_nano.json").read_text())["frames"]
    to_map = world2map(np.loadtxt(root / "gravity-direction.txt"))
    names = sorted(given)[parity::2]
    frames: list[dict[str, Any]] = []
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
        for k, name in enumerate(names):
            camera2map = to_map @ np.loadtxt(root / f"{name}.pose.txt")
            rotation = camera2map[:3, :3]
            u, _, vt = np.linalg.svd(rotation)
            frame: dict[str, Any] = {
                "t": float(k), "camera": "kinect",
                "pose": {"position": camera2map[:3, 3].tolist(),
                         "orientation": Rotation.from_matrix(u @ vt).as_quat().tolist()},
                "depth": f"depth/{name}.png",
            }
            if edit_depth is None:
                archive.write(root / f"{name}.depth.png", frame["depth"])
            else:
                depth = np.asarray(Image.open(root / f"{name}.depth.png"))
                archive.writestr(frame["depth"], png16(edit_depth(depth, camera2map)))
            if detect:
                frame["rgb"] = f"rgb/{name}.jpg"
                archive.write(root / f"{name}.color.jpg", frame["rgb"])
            else:
                # raw YOLOX boxes overhang the image by a few pixels; the contract
                # wants them inside, so the "robot" clips them
                frame["detections"] = [
                    {"label": d["label"], "confidence": d["score"],
                     "bbox": np.clip(d["bbox_xyxy"], 0, [640, 480, 640, 480]).tolist()}
                    for d in given[name]]
            frames.append(frame)
        manifest = {
            "format": "objmap.session/1", "name": f"kitchen {parity}", "robot": "kinect",
            "started_at": f"2026-12-13T{hour:02d}:00:00Z",
            "ended_at": f"2026-12-13T{hour:02d}:10:00Z",
            "cameras": {"kinect": CAMERA}, "frames": frames,
        }
        archive.writestr("manifest.json", json.dumps(manifest))
    return buffer.getvalue()


def upload_both(client: TestClient, detect: bool) -> dict[str, Any]:
    root = shared_data("real", "rgbd_7scenes_redkitchen")
    assert client.put("/api/v1/sites/kitchen", json={"name": "Kitchen"},
                      headers=ADMIN_HEADERS).status_code in (200, 201)
    ids = []
    for parity in (0, 1):
        r = client.post("/api/v1/sites/kitchen/sessions",
                        content=kitchen_bundle(root, parity, 8 + parity, detect),
                        headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
        assert r.status_code == 202, r.text
        job = wait_for_job(client, r.json()["job"]["id"], timeout=300)
        assert job["status"] == "succeeded", job
        ids.append(r.json()["session"]["id"])
    r = client.get("/api/v1/sites/kitchen/diff", params={"from": ids[0], "to": ids[1]},
                   headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def test_kitchen_halves_with_the_given_boxes_have_no_changes(client: TestClient) -> None:
    doc = upload_both(client, detect=False)
    counts = doc["counts"]
    assert (counts["new"], counts["missing"], counts["moved"]) == (0, 0, 0), doc
    assert counts["unchanged"] > 0, doc


@pytest.mark.slow
def test_kitchen_halves_with_server_side_detection_have_no_changes(
    tmp_path: Path, postgres_available: bool,
) -> None:
    model = shared_data("real", "models", "yolox_nano.onnx")
    with migrated_database("sqlite", tmp_path, postgres_available) as url, \
            serve(tmp_path / "app", url, detector_model=model) as client:
        doc = upload_both(client, detect=True)
    counts = doc["counts"]
    assert (counts["new"], counts["missing"], counts["moved"]) == (0, 0, 0), doc
    assert counts["unchanged"] > 0, doc
