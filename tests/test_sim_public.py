"""sim-public: the sample sessions are ingested through the service and their diffs scored
against ground truth (skipped with a message when ../shared is absent).

The floors below are the figures measured with ``objmap evaluate`` (see the README's
Quality section) less a small margin, so that a regression fails the suite.
"""

from __future__ import annotations

import pytest

from app.evaluation_run import evaluate_scenario
from tests.conftest import shared_data

FLOORS = {
    "public-a": {"sessions": 7, "change_f1": 0.93, "static_accuracy": 0.97},
    "public-b": {"sessions": 8, "change_f1": 0.94, "static_accuracy": 0.95},
}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(FLOORS))
def test_scenario_scores(scenario: str) -> None:
    report = evaluate_scenario(shared_data("sim-public", scenario))
    floors = FLOORS[scenario]
    assert report["sessions"] == floors["sessions"]
    assert report["change_f1"] >= floors["change_f1"], report["pairs"]
    assert report["static_accuracy"] >= floors["static_accuracy"]
    assert report["false_missing"] == 0, report["pairs"]


@pytest.mark.slow
def test_alarm_answer_lists_the_taken_items() -> None:
    report = evaluate_scenario(shared_data("sim-public", "public-a"))
    (alarm,) = report["alarms"]
    assert alarm["status"] == "answered"
    assert alarm["answer_session_is_expected"]
    assert alarm["taken"] == 3
    assert alarm["taken_reported_missing"] == alarm["taken"]
    # ranked by surprise: every taken item above the answer's moves and above every
    # ordinary move of the day before the alarm
    assert alarm["moves_of_the_day"] > 0
    assert alarm["taken_ranked_above_moves"], alarm
    assert alarm["summary"].startswith("Missing since 19:30: "), alarm["summary"]
