"""Scenario folders: writer/reader round trip, and reading sim-public."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from app.simulator import Scenario, SimConfig, read_scenario, simulate, write_scenario
from app.simulator.files import GT_FILES


def test_round_trip(demo: Scenario, tmp_path: Path) -> None:
    folder = write_scenario(demo, tmp_path / "demo")
    assert (folder / "index.json").is_file()
    for meta in demo.sessions:
        assert (folder / meta["file"]).is_file()
    for name in GT_FILES:
        assert (folder / "gt" / f"{name}.json").is_file()
    back = read_scenario(folder)
    assert back.name == demo.name
    assert back.index == demo.index
    assert back.manifests == demo.manifests
    assert back.gt_sessions == demo.gt_sessions
    assert back.gt_pairs == demo.gt_pairs
    assert back.gt_alarms == demo.gt_alarms
    assert back.gt_movability == demo.gt_movability
    assert back.gt_world == demo.gt_world
    assert back.config is None and back.world is None


def test_missing_file_is_reported(demo: Scenario, tmp_path: Path) -> None:
    folder = write_scenario(demo, tmp_path / "demo")
    (folder / "gt" / "pairs.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"pairs\.json"):
        read_scenario(folder)


def test_reads_sim_public(public_a: Path, manifest_checker: Callable[..., None]) -> None:
    scenario = read_scenario(public_a)
    assert scenario.name == "public-a"
    assert len(scenario.manifests) == len(scenario.sessions) == 7
    for manifest in scenario.manifests:
        manifest_checker(manifest)
    assert scenario.eval_pairs[3] == (3, 4, "alarm")
    assert scenario.pair(0, 1)["counts"]["missing"] >= 0
    assert scenario.gt_alarms[0]["taken"]
    assert "per_class" in scenario.gt_movability
    assert set(scenario.gt_world["rooms"]) == {"living room", "kitchen", "bedroom", "office"}


def test_same_shapes_as_sim_public(public_a: Path, demo: Scenario) -> None:
    """Our documents carry the same keys as the reference ones."""
    ref = read_scenario(public_a)
    assert set(ref.index) == set(demo.index)
    assert set(ref.sessions[0]) == set(demo.sessions[0])
    assert set(ref.manifests[0]) == set(demo.manifests[0])
    ref_frame = next(f for f in ref.manifests[0]["frames"] if f["detections"])
    our_frame = next(f for f in demo.manifests[0]["frames"] if f["detections"])
    assert set(ref_frame) == set(our_frame)
    assert set(ref_frame["detections"][0]) == set(our_frame["detections"][0])
    assert set(ref.gt_sessions[0]["instances"][0]) == set(demo.gt_sessions[0]["instances"][0])
    ref_entry_keys = {k for p in ref.gt_pairs for e in p["entries"] for k in e}
    our_entry_keys = {k for p in demo.gt_pairs for e in p["entries"] for k in e}
    assert our_entry_keys <= ref_entry_keys | {"nominal", "reason"}
    assert set(ref.gt_pairs[0]) == set(demo.gt_pairs[0])
    assert set(ref.gt_alarms[0]) == set(demo.gt_alarms[0])
    assert set(ref.gt_movability) == set(demo.gt_movability)
    assert set(ref.gt_movability["instances"][0]) == set(demo.gt_movability["instances"][0])
    assert set(ref.gt_world) == set(demo.gt_world)
    ref_support = ref.gt_world["supports"][0]
    assert set(ref_support) == set(demo.gt_world["supports"][0])
    json.dumps(demo.index)


def test_simulates_from_the_reference_config(public_a: Path,
                                             manifest_checker: Callable[..., None]) -> None:
    """The generator config stored in sim-public's index.json drives our simulator too."""
    config = SimConfig.from_dict(read_scenario(public_a).index["config"])
    scenario = simulate(config, np.random.default_rng(config.seed))
    assert len(scenario.manifests) == 7
    assert (3, 4, "alarm") in scenario.eval_pairs
    manifest_checker(scenario.manifests[4])
