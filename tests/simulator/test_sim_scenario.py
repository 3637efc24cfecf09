"""Scenario generation: determinism, manifest structure, timing, misalignment, demo."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from app.simulator import Scenario, SimConfig, demo_config, demo_scenario, simulate
from app.simulator.detector import Misalignment
from app.simulator.geometry import matrix_from_quat


def _without_timing(s: Scenario) -> dict[str, object]:
    index = {k: v for k, v in s.index.items() if k != "generated_in_s"}
    return {"index": index, "manifests": s.manifests, "sessions": s.gt_sessions,
            "pairs": s.gt_pairs, "alarms": s.gt_alarms, "movability": s.gt_movability,
            "world": s.gt_world}


def test_same_seed_same_scenario(demo: Scenario) -> None:
    again = demo_scenario()
    assert _without_timing(again) == _without_timing(demo)


def test_other_seed_other_scenario(demo: Scenario) -> None:
    other = demo_scenario(seed=8)
    assert other.manifests[0]["frames"] != demo.manifests[0]["frames"]


def test_rng_is_the_only_source_of_randomness() -> None:
    config = replace(demo_config(), days=1, alarms=(), session_overrides={})
    np.random.seed(1)
    a = simulate(config, np.random.default_rng(3))
    np.random.seed(2)
    b = simulate(config, np.random.default_rng(3))
    assert _without_timing(a) == _without_timing(b)


def test_demo_is_small_and_fast() -> None:
    started = time.perf_counter()
    scenario = demo_scenario()
    assert time.perf_counter() - started < 3.0
    assert len(scenario.gt_world["rooms"]) == 4
    assert 6 <= len(scenario.manifests) <= 8
    days = {m["started_at"][:10] for m in scenario.manifests}
    assert len(days) == 3
    kinds = [s["kind"] for s in scenario.sessions]
    assert "alarm_response" in kinds
    assert any(s["coverage"] == "partial" for s in scenario.sessions)


def test_manifests_are_valid(demo: Scenario, manifest_checker: Callable[..., None],
                             known_labels: set[str]) -> None:
    for manifest in demo.manifests:
        manifest_checker(manifest, known_labels)
    starts = [m["started_at"] for m in demo.manifests]
    assert starts == sorted(starts)
    for before, after in zip(demo.manifests, demo.manifests[1:], strict=False):
        assert before["ended_at"] < after["started_at"]


def test_frames_without_detections_are_empty_lists(demo: Scenario) -> None:
    frames = [f for m in demo.manifests for f in m["frames"]]
    assert any(f["detections"] == [] for f in frames)
    assert all("detections" in f for f in frames)


def test_camera_height_and_pitch(demo: Scenario) -> None:
    for frame in demo.manifests[0]["frames"]:
        assert abs(frame["pose"]["position"][2] - 1.1) < 0.02
        forward = matrix_from_quat(np.array(frame["pose"]["orientation"]))[:, 2]
        pitch = math.degrees(math.asin(-forward[2]))
        assert 17.0 - 1e-6 <= pitch <= 23.0 + 1e-6


def test_frame_spacing(demo: Scenario) -> None:
    frames = demo.manifests[0]["frames"]
    for a, b in itertools.pairwise(frames):
        step = math.dist(a["pose"]["position"], b["pose"]["position"])
        ra = matrix_from_quat(np.array(a["pose"]["orientation"]))
        rb = matrix_from_quat(np.array(b["pose"]["orientation"]))
        turn = math.degrees(math.acos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1)))
        assert step <= 0.4 + 1e-3 and turn <= 20.0 + 0.01


def test_boxes_are_in_the_session_frame(demo: Scenario) -> None:
    """Detections match the true positions once the session's misalignment is applied."""
    k = 3
    meta = demo.sessions[k]
    m = meta["misalignment"]
    mis = Misalignment(tuple(m["t"]), m["yaw"], tuple(m["about"]))
    truth = [i for i in demo.gt_sessions[k]["instances"] if i["present"]]
    expected = {i["gt_id"]: mis.apply_points(np.array(i["position"])) for i in truth}
    residuals = []
    for frame in demo.manifests[k]["frames"]:
        for det in frame["detections"]:
            c = np.array(det["box3d"]["center"])
            same = [g for g in truth if g["label"] == det["label"]]
            if not same:
                continue
            best = min(same, key=lambda g: np.linalg.norm(expected[g["gt_id"]] - c))
            r = c - expected[best["gt_id"]]
            if np.linalg.norm(r) < 0.3:
                residuals.append(r)
    res = np.array(residuals)
    assert len(res) > 100
    assert np.all(np.abs(res.mean(axis=0)[:2]) < 0.01)
    assert math.hypot(*m["t"]) > 0 or k == 0


def test_session_zero_defines_the_frame(demo: Scenario) -> None:
    assert demo.sessions[0]["misalignment"]["t"] == [0.0, 0.0]
    assert demo.sessions[0]["misalignment"]["yaw"] == 0.0
    others = [s["misalignment"] for s in demo.sessions[1:]]
    assert all(abs(o["yaw"]) < math.radians(5) and math.hypot(*o["t"]) < 0.2 for o in others)


def test_index_shape(demo: Scenario) -> None:
    index = demo.index
    for key in ("scenario", "seed", "level", "generated_in_s", "sessions", "alarms",
                "eval_pairs", "config"):
        assert key in index
    for s in index["sessions"]:
        assert set(s) == {"index", "name", "kind", "started_at", "ended_at", "coverage",
                          "skipped_rooms", "file", "bundle", "n_frames", "n_detections",
                          "misalignment"}
        manifest = demo.manifests[s["index"]]
        assert s["n_frames"] == len(manifest["frames"])
        assert s["n_detections"] == sum(len(f["detections"]) for f in manifest["frames"])
    assert SimConfig.from_dict(index["config"]) == demo_config()


def test_alarm_timeline(demo: Scenario) -> None:
    (alarm,) = demo.alarms
    ref, ans = alarm["reference_session"], alarm["answer_session"]
    assert demo.sessions[ref]["ended_at"] < alarm["fired_at"] < demo.sessions[ans]["started_at"]
    assert (ref, ans, "alarm") in demo.eval_pairs
    (gt,) = demo.gt_alarms
    assert gt["taken"] and gt["added"]


def test_ghost_is_reported_repeatedly() -> None:
    detector = replace(demo_config().detector, ghosts=1, ghost_p=1.0, fp_rate=0.0)
    config = replace(demo_config(), days=1, alarms=(), session_overrides={}, detector=detector)
    scenario = simulate(config, np.random.default_rng(5))
    (ghost,) = scenario.gt_world["ghosts"]
    hits = [d for f in scenario.manifests[0]["frames"] for d in f["detections"]
            if d["label"] == ghost["label"]
            and math.dist(d["box3d"]["center"], ghost["center"]) < 0.2]
    assert len(hits) >= 2


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="layout"):
        simulate(SimConfig(layout="castle"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="alarm"):
        simulate(replace(demo_config(), alarms=(replace(demo_config().alarms[0],
                                                        after_session=99),)),
                 np.random.default_rng(0))
