"""Patrols: partial patrols leave objects unobserved; paths and spins."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from app.simulator import demo_config, simulate
from app.simulator.patrol import RobotConfig, plan_patrol, room_order
from app.simulator.world import DEFAULT_ITEMS, build_world


def test_partial_patrol_leaves_objects_unobserved() -> None:
    config = replace(demo_config(), days=1, alarms=(), session_overrides={1: ("bedroom",)})
    scenario = simulate(config, np.random.default_rng(21))
    meta = scenario.sessions[1]
    assert meta["coverage"] == "partial" and meta["skipped_rooms"] == ["bedroom"]
    assert meta["n_frames"] < scenario.sessions[0]["n_frames"]
    bedroom = [i for i in scenario.gt_sessions[1]["instances"]
               if i["room"] == "bedroom" and i["present"]]
    # an item carried into the skipped bedroom from a place the patrol saw is `missing`
    # by sim-public's rules: only what was in the bedroom before is hidden by skipping it
    before = {i["gt_id"]: i["room"] for i in scenario.gt_sessions[0]["instances"]}
    hidden = [i for i in bedroom if i["visible_frames"] == 0
              and before.get(i["gt_id"]) == "bedroom"]
    assert bedroom and len(hidden) >= len(bedroom) / 2
    pair = scenario.pair(0, 1)
    types = {e["gt_id"]: e["type"] for e in pair["entries"]}
    observed_before = {i["gt_id"] for i in scenario.gt_sessions[0]["instances"]
                       if i["visible_frames"] >= 2}
    for inst in hidden:
        if inst["gt_id"] in observed_before:
            assert types[inst["gt_id"]] == "unobserved"
    assert pair["counts"]["unobserved"] > 0
    assert all(types.get(i["gt_id"]) != "missing" for i in hidden)


def test_patrol_visits_every_room_and_spins() -> None:
    rng = np.random.default_rng(0)
    world, _ = build_world("home5", DEFAULT_ITEMS, rng)
    robot = RobotConfig()
    patrol = plan_patrol(world, robot, rng)
    assert set(patrol.visited_rooms) == {r.name for r in world.rooms}
    assert patrol.skipped_rooms == ()
    for room in world.rooms:
        x0, y0, x1, y1 = room.rect
        inside = ((patrol.positions[:, 0] > x0) & (patrol.positions[:, 0] < x1)
                  & (patrol.positions[:, 1] > y0) & (patrol.positions[:, 1] < y1))
        assert inside.sum() >= 18, room.name
    assert np.all(np.diff(patrol.times) > 0)
    q = patrol.quaternions()
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_room_order_is_depth_first() -> None:
    world, _ = build_world("home4", {}, np.random.default_rng(0))
    assert room_order(world, "living room") == ["living room", "kitchen", "office", "bedroom"]
