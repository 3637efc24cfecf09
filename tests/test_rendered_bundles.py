"""Issue 3's quality bar on bundles rendered from the simulator: the same sessions at the
box3d level and as L2 bundles (2D boxes + ray-cast depth, ``app.simulator.rgbd``), both
through the service's ingest and worker on SQLite (``OBJMAP_DEPTH_VISIBILITY`` on),
scored against the simulator's ground
truth (``app.evaluation``): change F1 within ``L2_GAP`` of box3d, and no false
``missing``, in particular for the objects the depth shows hidden (items behind walls,
furniture and counters; the bedroom's items seen through its walls while session 5
skips it).

The scenarios are the demo's home (4 rooms, 7 sessions over 3 days, an alarm, session 5
partial) for two seeds; ``L2_SESSIONS`` are rendered, the others stay box3d (as in
sim-public public-a, whose L2 bundle is its partial session 5). The geometric step
(issue 4, scored on its own by ``app.evaluation_geometry``) is off.

Measured (depth test on): change F1 box3d 1.000 and 1.000, L2 1.000 and 0.984 for seeds
1 and 2 (mean gap 0.008; 0.952 for seed 2 before the map update looked at the 2D boxes,
``image_agreement``), no false ``missing``; 1.000 and 0.938 before the lifting took
the 2D box's bounds (``app.domain.lifting``: the box of the depth piece that ends within
the 2D box, as tall as the 2D box where the depth misses a chair's back). Before the
lifting looked beyond each 2D box (a depth region that runs on beyond the box is a
neighbour, and a prior box stands at the near surface whose size matches the box) L2 was
0.895 and 0.923: chairs pushed together at the dining table were lifted as one box or
placed at the chair in front, giving false new chairs and moves. With every session
rendered the bar is not met (README, "Every session rendered").
``test_rendered_l2_sessions_meet_the_issue_bar`` asserts the issue's bar;
``L2_FLOOR`` bounds each seed's gap.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.evaluation_run import evaluate_scenario
from app.simulator import demo_config, simulate, write_scenario

SEEDS = (1, 2)
L2_SESSIONS = (5,)
L2_GAP = 0.05  # issue 3
L2_FLOOR = 0.1  # per seed; measured gaps 0.000 and 0.016 (the bar is on their mean)
_CACHE: dict[int, tuple[Path, dict[str, Any], dict[str, Any]]] = {}


def _scored(seed: int, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    """The scenario of ``seed`` with its ``L2_SESSIONS`` rendered (once per run), and its
    scores at box3d and with those sessions as L2 bundles."""
    if seed not in _CACHE:
        scenario = simulate(demo_config(seed), np.random.default_rng(seed))
        folder = write_scenario(scenario, tmp_path_factory.mktemp(f"rendered-{seed}"),
                                bundles=L2_SESSIONS, bundle_seed=seed)
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("OBJMAP_GEOMETRY", "false")
            patch.setenv("OBJMAP_DEPTH_VISIBILITY", "true")  # the occlusion test under test
            _CACHE[seed] = (folder, evaluate_scenario(folder),
                            evaluate_scenario(folder, bundles=True))
    return _CACHE[seed]


def _load(path: Path) -> Any:
    return json.loads(path.read_text())


def _hidden(folder: Path) -> set[int]:
    """gt_ids hidden (centre in view, body out of sight) in some frame of a rendered
    session."""
    return {int(i["gt_id"]) for s in _load(folder / "gt" / "rgbd.json")
            for i in s["instances"] if i["frames_hidden"]}


def _hidden_unobserved(folder: Path) -> set[int]:
    """gt_ids the ground truth calls ``unobserved`` in a pair whose ``to`` session was
    rendered, and whose centre was in that session's view but hidden in every frame: the
    objects a depth test that sees through walls would report missing."""
    rendered = {s["index"]: {i["gt_id"]: i for i in s["instances"]}
                for s in _load(folder / "gt" / "rgbd.json")}
    out: set[int] = set()
    for pair in _load(folder / "gt" / "pairs.json"):
        stats = rendered.get(pair["to"])
        if stats is None:
            continue
        for entry in pair["entries"]:
            inst = stats.get(entry["gt_id"])
            if (entry["type"] == "unobserved" and inst is not None
                    and inst["frames_in_view"] > 0
                    and inst["frames_hidden"] == inst["frames_in_view"]):
                out.add(int(entry["gt_id"]))
    return out


pytestmark = [pytest.mark.slow,
              pytest.mark.filterwarnings("ignore::sqlalchemy.exc.SADeprecationWarning")]


@pytest.mark.parametrize("seed", SEEDS)
def test_no_false_missing_for_hidden_objects(
        seed: int, tmp_path_factory: pytest.TempPathFactory) -> None:
    """The rendered sessions hide objects (behind walls, the couch, counters; the
    bedroom's items while session 5 skips it), some of them in every frame that had
    them in view, and none of them is reported missing."""
    folder, box3d, l2 = _scored(seed, tmp_path_factory)
    for session in _load(folder / "gt" / "rgbd.json"):
        assert sum(1 for i in session["instances"] if i["frames_hidden"]) >= 5
    assert _hidden_unobserved(folder)
    assert box3d["false_missing"] == 0, box3d["pairs"]
    assert not set(l2["false_missing_gt_ids"]) & _hidden(folder), l2["pairs"]


@pytest.mark.parametrize("seed", SEEDS)
def test_rendered_l2_sessions_score_near_box3d(
        seed: int, tmp_path_factory: pytest.TempPathFactory) -> None:
    _, box3d, l2 = _scored(seed, tmp_path_factory)
    assert l2["sessions"] == box3d["sessions"] == 7
    assert l2["change_f1"] >= box3d["change_f1"] - L2_FLOOR, (
        seed, box3d["change_f1"], l2["change_f1"], l2["pairs"])


def test_rendered_l2_sessions_meet_the_issue_bar(
        tmp_path_factory: pytest.TempPathFactory) -> None:
    """Issue 3: change F1 within 0.05 of box3d (on average over the seeds), no false
    ``missing`` at all."""
    scores = [_scored(seed, tmp_path_factory) for seed in SEEDS]
    assert all(l2["false_missing"] == 0 for _, _, l2 in scores)
    gap = np.mean([box3d["change_f1"] - l2["change_f1"] for _, box3d, l2 in scores])
    assert gap <= L2_GAP, gap
