"""Ground-truth rules (sim-public README) on hand-made cases and on whole scenarios."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest

from app.simulator import Scenario, demo_config, simulate
from app.simulator.truth import BORDERLINE, NEVER_OBSERVED, TruthRules, pair_entries
from app.simulator.world import Instance, Vec3

Counts = dict[Vec3, int]


def _inst(gt_id: int, pos: Vec3, present: bool = True) -> Instance:
    return Instance(gt_id, "cup", pos, (0.08, 0.08, 0.1), 0.0, "kitchen", False, None, pos,
                    (pos,), present)


def _entries(before: Sequence[Instance], after: Sequence[Instance], counts: Counts,
             observed: Sequence[int] | None = None) -> dict[int, dict[str, object]]:
    def place_frames(points: Sequence[Vec3], owners: Sequence[int]) -> list[int]:
        return [counts.get(tuple(p), 0) for p in points]

    seen = [i.gt_id for i in before] if observed is None else observed
    return {int(e["gt_id"]): e for e in pair_entries(before, after, set(seen), place_frames,
                                                     TruthRules())}


A: Vec3 = (1.0, 1.0, 0.8)
A_SHIFTED: Vec3 = (1.1, 1.05, 0.8)
B: Vec3 = (3.0, 1.0, 0.8)


@pytest.mark.parametrize(
    ("after_pos", "present", "counts", "expected"),
    [
        (A, True, {A: 5}, "unchanged"),
        (A_SHIFTED, True, {A: 4, A_SHIFTED: 4}, "unchanged"),
        (A, True, {}, "unobserved"),
        (A, False, {A: 3}, "missing"),
        (A, False, {}, "unobserved"),
        (B, True, {B: 3, A: 3}, "moved"),
        (B, True, {B: 3}, "moved"),
        (B, True, {A: 3}, "missing"),
        (B, True, {}, "unobserved"),
    ],
)
def test_rules_for_an_instance_present_at_from(after_pos: Vec3, present: bool, counts: Counts,
                                               expected: str) -> None:
    entry = _entries([_inst(0, A)], [_inst(0, after_pos, present)], counts)[0]
    assert entry["type"] == expected
    assert entry["before"] is not None
    if expected in ("moved", "unchanged"):
        assert entry["after"] is not None
    if expected in ("missing", "unobserved"):
        assert entry["after"] is None


def test_new_instances() -> None:
    before = [_inst(0, A)]
    after = [_inst(0, A), _inst(1, B), _inst(2, (5.0, 5.0, 0.8)), _inst(3, (6.0, 6.0, 0.8))]
    got = _entries(before, after, {A: 3, B: 3, (6.0, 6.0, 0.8): 1})
    assert got[1]["type"] == "new" and got[1]["before"] is None and got[1]["after"] is not None
    assert 2 not in got
    assert got[3]["type"] == "dont_care" and got[3]["reason"] == BORDERLINE


def test_never_observed_is_dont_care() -> None:
    got = _entries([_inst(0, A)], [_inst(0, A, present=False)], {A: 5}, observed=[])
    assert got[0]["type"] == "dont_care" and got[0]["reason"] == NEVER_OBSERVED


@pytest.mark.parametrize(
    ("after_pos", "present", "counts", "nominal"),
    [
        (A, False, {A: 1}, "unobserved"),
        (A, True, {A: 1}, "unobserved"),
        (B, True, {A: 5, B: 1}, "missing"),
    ],
)
def test_borderline_is_dont_care(after_pos: Vec3, present: bool, counts: Counts,
                                 nominal: str) -> None:
    entry = _entries([_inst(0, A)], [_inst(0, after_pos, present)], counts)[0]
    assert entry["type"] == "dont_care"
    assert entry["nominal"] == nominal and entry["reason"] == BORDERLINE


def test_absent_at_both_has_no_entry() -> None:
    gone = _inst(0, A, present=False)
    assert _entries([gone], [gone], {A: 5}) == {}


def _recomputed(entry: dict[str, object], min_frames: int = 2) -> str:
    vb, va = int(entry["vis_before_place"]), int(entry["vis_after_place"])
    if entry["before"] is None:
        return "new" if va >= min_frames else "dont_care"
    if "displacement" not in entry:
        return "missing" if vb >= min_frames else "unobserved"
    if float(entry["displacement"]) <= 0.3:
        return "unchanged" if max(vb, va) >= min_frames else "unobserved"
    if va >= min_frames:
        return "moved"
    return "missing" if vb >= min_frames else "unobserved"


def test_scenario_entries_follow_the_rules(demo: Scenario) -> None:
    for pair in demo.gt_pairs:
        assert sum(pair["counts"].values()) == len(pair["entries"])
        for e in pair["entries"]:
            if e["type"] != "dont_care":
                assert e["type"] == _recomputed(e), (pair["from"], pair["to"], e)


def test_taken_items_are_missing(demo: Scenario) -> None:
    (alarm,) = demo.gt_alarms
    pair = demo.pair(alarm["reference_session"], alarm["answer_session"])
    entries = {e["gt_id"]: e for e in pair["entries"]}
    for gt_id in alarm["taken"]:
        e = entries[gt_id]
        if e["vis_before_place"] >= 2:
            assert e["type"] == "missing"
    assert pair["counts"]["missing"] >= 1
    for gt_id in alarm["added"]:
        assert entries[gt_id]["type"] in ("new", "dont_care")


def test_eval_pairs_start_from_full_sessions(demo: Scenario) -> None:
    coverage = {s["index"]: s["coverage"] for s in demo.sessions}
    for a, b, _ in demo.eval_pairs:
        assert a < b and coverage[a] == "full"
    assert [(p["from"], p["to"]) for p in demo.gt_pairs] == [(a, b) for a, b, _ in
                                                             demo.eval_pairs]


def test_no_displacement_near_the_threshold() -> None:
    config = replace(demo_config(), days=5, dynamics_scale=1.5, alarms=(),
                     session_overrides={})
    scenario = simulate(config, np.random.default_rng(11))
    states = [{i["gt_id"]: i for i in s["instances"]} for s in scenario.gt_sessions]
    n_moves = 0
    for a in range(len(states)):
        for b in range(a + 1, len(states)):
            for gt_id, inst in states[a].items():
                other = states[b][gt_id]
                if inst["present"] and other["present"]:
                    d = math.dist(inst["position"], other["position"])
                    assert not 0.2 <= d < 0.35, (a, b, gt_id, d)
                    n_moves += d >= 0.35
    assert n_moves > 0


def test_movability_rates(demo: Scenario) -> None:
    per_class = demo.gt_movability["per_class"]
    for label, stats in per_class.items():
        assert 0.0 <= stats["rate"] <= 1.0, label
        if stats["transitions"]:
            assert stats["rate"] == round(stats["events"] / stats["transitions"], 4)
    for fixed in ("couch", "bed", "refrigerator", "tv", "dining table"):
        assert per_class[fixed]["rate"] == 0.0
    for inst in demo.gt_movability["instances"]:
        assert inst["static"] == (not inst["events"])


def test_place_visibility_matches_instance_visibility(demo: Scenario) -> None:
    """The frames that see an instance's current place are the frames that see it."""
    for pair in demo.gt_pairs:
        seen = {i["gt_id"]: i["visible_frames"] for i in demo.gt_sessions[pair["to"]]["instances"]}
        for e in pair["entries"]:
            if e["type"] in ("unchanged", "moved", "new"):
                assert e["vis_after_place"] == seen[e["gt_id"]]
