"""The simulator's dynamics rates are per day, scaled by the time between patrols."""

from __future__ import annotations

import numpy as np

from app.simulator import SimConfig, simulate
from app.simulator.dynamics import ClassDynamics
from app.simulator.scenario import PartialConfig


def _present_cups(session_times: tuple[str, ...], days: int, seed: int) -> list[int]:
    """Cups present in each session of a home whose 12 cups are all removed once a day."""
    config = SimConfig(
        name="rates", seed=seed, layout="home4", days=days, session_times=session_times,
        items={"cup": 12}, dynamics={"cup": ClassDynamics(remove=1.0)},
        partial=PartialConfig(prob=0.0), alarms=(),
    )
    scenario = simulate(config, np.random.default_rng(seed))
    return [sum(1 for i in s["instances"] if i["label"] == "cup" and i["present"])
            for s in scenario.gt_sessions]


def test_a_rate_per_day_applies_in_part_to_a_six_hour_gap() -> None:
    # 6 hours are a quarter of a day: each cup goes with probability 1/4, so keeping
    # none of 12 (what a per-transition rate of 1 does) has probability 0.25**12 ~ 6e-8
    present = _present_cups(("06:00", "12:00"), days=1, seed=3)
    assert present[0] == 12
    assert 4 <= present[1] <= 12


def test_a_rate_per_day_applies_in_full_to_a_day() -> None:
    present = _present_cups(("06:00",), days=2, seed=3)
    assert present == [12, 0]
