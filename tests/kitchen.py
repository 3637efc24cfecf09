"""The real 7-Scenes RedKitchen frames of ../shared/data/real (tests only; non-commercial
data, see its MANIFEST): depth, gravity-aligned poses and the YOLOX-nano detections."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.domain.labels import normalise_label
from app.domain.observations import Camera
from app.evaluation_geometry import world2map
from tests.rendering import o3d

FloatArray = NDArray[np.float64]

# camera-intrinsics.txt: fx = fy = 585, cx = 320, cy = 240; depth in millimetres
CAMERA = Camera(width=640, height=480, fx=585.0, fy=585.0, cx=320.0, cy=240.0,
                depth_scale=1000.0, min_range=0.3, max_range=4.0)


@dataclass(frozen=True)
class Kitchen:
    """F frames: ``depth`` (F, 480, 640) uint16 mm, ``camera2map`` (F, 4, 4) with the map
    frame's z up (the world frame turned so that gravity is −z), and per frame the
    detections as (labels, confidences (K,), bboxes (K, 4))."""

    names: list[str]
    depth: NDArray[np.uint16]
    camera2map: FloatArray
    detections: list[tuple[list[str], FloatArray, FloatArray]]


@functools.cache
def load_kitchen(root: Path) -> Kitchen:
    """The 100 frames under ``root``, read once per test session."""
    frames = json.loads((root / "detections_yolox_nano.json").read_text())["frames"]
    to_map = world2map(np.loadtxt(root / "gravity-direction.txt"))
    names = sorted(frames)
    depth = np.stack([
        np.asarray(o3d.io.read_image(str(root / f"{name}.depth.png"))) for name in names
    ])
    poses = np.stack([to_map @ np.loadtxt(root / f"{name}.pose.txt") for name in names])
    detections = []
    for name in names:
        rows = frames[name]
        detections.append((
            [normalise_label(r["label"]) for r in rows],
            np.array([r["score"] for r in rows], float),
            np.array([r["bbox_xyxy"] for r in rows], float).reshape(-1, 4),
        ))
    return Kitchen(names, depth, poses, detections)
