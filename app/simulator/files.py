"""Scenario folders on disk, in the sim-public layout.

    index.json              sessions, alarms, eval_pairs, config
    sessions/NNN.json       objmap.session/1 manifests (as named by index `file`)
    bundles/NNN.zip         with `bundles`: the sessions at level L2 (2D boxes and depth
                            PNGs rendered by `rgbd`; index `bundle` names them)
    gt/sessions.json        per-session instances
    gt/pairs.json           per-pair expected change entries
    gt/alarms.json          alarms with the gt_ids taken and added
    gt/movability.json      per-class move rates, per-instance static flags
    gt/world.json           rooms, doors, walls, structures, supports, ghosts
    gt/rgbd.json            with `bundles`: per rendered session, the frames in which
                            each instance's centre was in view, and hidden

This is the only simulator module that touches the file system.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from app.simulator.rgbd import RgbdConfig, render_sessions
from app.simulator.scenario import Scenario

GT_FILES = ("sessions", "pairs", "alarms", "movability", "world")


def _dump(path: Path, data: Any, *, indent: int | None = None) -> None:
    """Write JSON: indented for index.json, compact for the large files."""
    path.parent.mkdir(parents=True, exist_ok=True)
    separators = None if indent is not None else (",", ":")
    path.write_text(json.dumps(data, indent=indent, separators=separators) + "\n",
                    encoding="utf-8")


def _load(path: Path) -> Any:
    """Read a JSON file, saying which one is missing."""
    if not path.is_file():
        raise FileNotFoundError(f"scenario file missing: {path}")
    return json.loads(path.read_text(encoding="utf-8"))


def write_scenario(scenario: Scenario, folder: str | Path, *,
                   bundles: bool | Sequence[int] = False, bundle_seed: int = 0) -> Path:
    """Write `scenario` into `folder` (created if needed); returns the folder path.
    `bundles`: also its sessions (True: all, or these indices) as L2 bundles
    (`write_bundles`)."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    _dump(root / "index.json", scenario.index, indent=1)
    for meta, manifest in zip(scenario.sessions, scenario.manifests, strict=True):
        _dump(root / meta["file"], manifest)
    gt = {
        "sessions": scenario.gt_sessions,
        "pairs": scenario.gt_pairs,
        "alarms": scenario.gt_alarms,
        "movability": scenario.gt_movability,
        "world": scenario.gt_world,
    }
    for name in GT_FILES:
        _dump(root / "gt" / f"{name}.json", gt[name])
    if bundles is not False:
        write_bundles(scenario, root, None if bundles is True else list(bundles), bundle_seed)
    return root


def _png(depth: np.ndarray) -> bytes:
    """A 16-bit PNG of a depth image (fast compression: the bundle is a test fixture)."""
    out = io.BytesIO()
    Image.fromarray(depth).save(out, "PNG", compress_level=1)
    return out.getvalue()


def write_bundles(scenario: Scenario, folder: str | Path, sessions: Sequence[int] | None = None,
                  seed: int = 0, config: RgbdConfig = RgbdConfig()) -> list[dict[str, Any]]:
    """Render sessions of `scenario` (all, or the indices `sessions`) as L2 bundles into
    `folder`/bundles/NNN.zip (`manifest.json` and `depth/NNNNNN.png`), name them in
    index.json's `bundle` and write gt/rgbd.json; returns its entries."""
    root = Path(folder)
    (root / "bundles").mkdir(parents=True, exist_ok=True)
    index = json.loads(json.dumps(scenario.index))
    stats: list[dict[str, Any]] = []
    for rendered in render_sessions(scenario, sessions, seed, config):
        name = f"bundles/{rendered.index:03d}.zip"
        with zipfile.ZipFile(root / name, "w") as archive:
            for k, image in enumerate(rendered.depth):
                archive.writestr(f"depth/{k:06d}.png", _png(image), zipfile.ZIP_STORED)
            archive.writestr("manifest.json", json.dumps(rendered.manifest, separators=(",", ":")),
                             zipfile.ZIP_DEFLATED)
        index["sessions"][rendered.index]["bundle"] = name
        stats.append({
            "index": rendered.index, "bundle": name, "seed": seed,
            "frames": len(rendered.depth), "dropped_detections": rendered.dropped,
            "instances": [{"gt_id": g, "frames_in_view": rendered.in_view[g],
                           "frames_hidden": rendered.hidden[g]} for g in sorted(rendered.in_view)],
        })
    _dump(root / "index.json", index, indent=1)
    _dump(root / "gt" / "rgbd.json", stats)
    return stats


def read_scenario(folder: str | Path) -> Scenario:
    """Read a scenario folder (ours or sim-public's): index, manifests and ground truth."""
    root = Path(folder)
    index = _load(root / "index.json")
    manifests = [_load(root / meta["file"]) for meta in index["sessions"]]
    gt = {name: _load(root / "gt" / f"{name}.json") for name in GT_FILES}
    return Scenario(
        name=str(index.get("scenario", root.name)),
        index=index,
        manifests=manifests,
        gt_sessions=gt["sessions"],
        gt_pairs=gt["pairs"],
        gt_alarms=gt["alarms"],
        gt_movability=gt["movability"],
        gt_world=gt["world"],
    )
