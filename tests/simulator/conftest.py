"""Shared fixtures of the simulator tests: a demo scenario and a manifest checker."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from app.simulator import Scenario, demo_scenario
from app.simulator.detector import CONFUSABLE
from app.simulator.world import FURNITURE_LABELS, ITEM_SPECS

REPO_ROOT = Path(__file__).resolve().parents[2]
KNOWN_LABELS = FURNITURE_LABELS | set(ITEM_SPECS) | {x for v in CONFUSABLE.values() for x in v}


def shared_dir() -> Path:
    """The shared data folder: $OBJMAP_SHARED_DIR or `shared` next to the repository."""
    return Path(os.environ.get("OBJMAP_SHARED_DIR", REPO_ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def demo() -> Scenario:
    """The demo scenario, generated once per test run."""
    return demo_scenario()


@pytest.fixture(scope="session")
def public_a() -> Path:
    """sim-public/public-a, or skip when the shared data is not there."""
    path = shared_dir() / "data" / "sim-public" / "public-a"
    if not (path / "index.json").is_file():
        pytest.skip(f"../shared/data not found: {path}")
    return path


def check_manifest(manifest: dict[str, Any], labels: set[str] | None = None) -> None:
    """Assert that a manifest is a structurally valid L3 `objmap.session/1` manifest."""
    assert manifest["format"] == "objmap.session/1"
    assert manifest["started_at"].endswith("Z") and manifest["ended_at"].endswith("Z")
    assert manifest["started_at"] <= manifest["ended_at"]
    cams = manifest["cameras"]
    assert set(cams) == {"head"}
    cam = cams["head"]
    for key in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale", "min_range",
                "max_range"):
        assert key in cam
    frames = manifest["frames"]
    assert frames
    last_t = -math.inf
    for k, frame in enumerate(frames):
        where = f"frames[{k}]"
        assert frame["t"] >= last_t, where
        last_t = frame["t"]
        assert frame["camera"] == "head", where
        assert len(frame["pose"]["position"]) == 3, where
        quat = frame["pose"]["orientation"]
        assert len(quat) == 4 and abs(math.sqrt(sum(q * q for q in quat)) - 1.0) < 1e-3, where
        assert isinstance(frame["detections"], list), where
        for det in frame["detections"]:
            assert isinstance(det["label"], str) and det["label"], where
            if labels is not None:
                assert det["label"] in labels, (where, det["label"])
            assert 0.0 <= det["confidence"] <= 1.0, where
            u0, v0, u1, v1 = det["bbox"]
            assert 0 <= u0 < u1 <= cam["width"] and 0 <= v0 < v1 <= cam["height"], (where, det)
            box = det["box3d"]
            assert len(box["center"]) == 3 and len(box["size"]) == 3, where
            assert all(s > 0 for s in box["size"]), where
            assert -math.pi - 1e-6 <= box["yaw"] <= math.pi + 1e-6, where


@pytest.fixture(scope="session")
def manifest_checker() -> Callable[..., None]:
    """The structural manifest check, as a fixture."""
    return check_manifest


@pytest.fixture(scope="session")
def known_labels() -> set[str]:
    """Every label the simulator can report."""
    return set(KNOWN_LABELS)
