"""Scenario folders on disk, in the sim-public layout.

    index.json              sessions, alarms, eval_pairs, config
    sessions/NNN.json       objmap.session/1 manifests (as named by index `file`)
    gt/sessions.json        per-session instances
    gt/pairs.json           per-pair expected change entries
    gt/alarms.json          alarms with the gt_ids taken and added
    gt/movability.json      per-class move rates, per-instance static flags
    gt/world.json           rooms, doors, walls, structures, supports, ghosts

This is the only simulator module that touches the file system.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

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


def write_scenario(scenario: Scenario, folder: str | Path) -> Path:
    """Write `scenario` into `folder` (created if needed); returns the folder path."""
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
    return root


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
