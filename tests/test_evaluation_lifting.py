"""``app.evaluation_lifting`` on a session of the demo home rendered as an L2 bundle: it
matches lifted boxes to the instances their 2D boxes show, and tells the oriented box
from seed 003's box (measured on seed 1's session 0, every third frame: 81 boxes; the
oriented box 44 whole within 0.25 m of the truth, 6 farther, 31 partial, median error
0.035 m; seed 003's box 15 / 16 / 50, median 0.33 m)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.domain.lifting import LiftParams
from app.evaluation_lifting import LabelAccuracy, accuracy_table, lifting_accuracy, main
from app.simulator import demo_config, simulate, write_scenario


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    scenario = simulate(demo_config(1), np.random.default_rng(1))
    return write_scenario(scenario, tmp_path_factory.mktemp("lifting"), bundles=[0],
                          bundle_seed=1)


def _total(accuracy: dict[str, LabelAccuracy]) -> LabelAccuracy:
    total = LabelAccuracy()
    for counts in accuracy.values():
        total.add(counts)
    return total


def test_lifted_boxes_are_matched_to_their_instances_and_mostly_near_them(
    rendered: Path,
) -> None:
    accuracy = lifting_accuracy([rendered])
    total = _total(accuracy)
    assert {"chair", "cup", "tv"} <= set(accuracy)
    assert total.boxes == total.whole_near + total.whole_far + total.partial > 50
    assert total.prior_near + total.prior_far <= total.partial
    assert len(total.errors) == total.whole_near + total.whole_far
    assert total.whole_near > 5 * total.whole_far
    assert float(np.median(total.errors)) < 0.1


def test_the_oriented_box_is_nearer_the_truth_than_seed_003s(rendered: Path) -> None:
    oriented = _total(lifting_accuracy([rendered]))
    paper = _total(lifting_accuracy([rendered], params=LiftParams(method="paper")))
    assert oriented.boxes == paper.boxes  # the same 2D boxes, matched the same way
    assert oriented.whole_near > 1.5 * paper.whole_near
    assert np.median(oriented.errors) < 0.5 * np.median(paper.errors)


def test_the_table_and_the_command(rendered: Path, capsys: pytest.CaptureFixture[str]
                                   ) -> None:
    accuracy = lifting_accuracy([rendered], frame_step=9)
    table = accuracy_table(accuracy)
    assert table.row_count == len(accuracy) + 1 > 2  # a row per label and the total
    assert main([str(rendered), "--frame-step", "9"]) == 0
    assert "all" in capsys.readouterr().out
