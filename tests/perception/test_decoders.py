"""Output layouts to candidate boxes, on synthetic output tensors (app/perception/decoders.py).

Each test writes the raw values a model of that family would give for known boxes and
checks the decoded boxes, scores and classes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.perception.decoders import (
    decode_fastestdet,
    decode_yolov5,
    decode_yolov8,
    decode_yolox,
    yolox_anchor_count,
    yolox_grid,
)

C = 80


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_yolox_grid_for_416() -> None:
    grid, stride = yolox_grid((416, 416))
    assert len(grid) == yolox_anchor_count((416, 416)) == 52 * 52 + 26 * 26 + 13 * 13 == 3549
    assert grid[0].tolist() == [0, 0] and grid[1].tolist() == [1, 0]
    assert grid[52].tolist() == [0, 1]  # rows outer
    assert grid[2704].tolist() == [0, 0] and stride[2704] == 16
    assert stride[-1] == 32 and grid[-1].tolist() == [12, 12]
    assert not grid.flags.writeable


def test_yolox_rows_decode_relative_to_their_cell_and_stride() -> None:
    out = np.zeros((3549, 5 + C), np.float32)
    # a cup (class 41) on the stride-16 grid, cell (column 10, row 5)
    row = 2704 + 5 * 26 + 10
    out[row, :4] = [0.5, 0.25, math.log(3.0), math.log(2.0)]
    out[row, 4] = 0.9
    out[row, 5 + 41] = 0.8
    out[row, 5 + 40] = 0.3
    # below the threshold: objectness 0.9 · class 0.3
    out[7, 4], out[7, 5 + 0] = 0.9, 0.3
    found = decode_yolox(out, (416, 416), C, 0.35)
    assert len(found) == 1
    centre_u, centre_v = (10 + 0.5) * 16, (5 + 0.25) * 16
    np.testing.assert_allclose(found.boxes[0], [centre_u - 24, centre_v - 16, centre_u + 24,
                                                centre_v + 16], rtol=1e-6)
    assert found.scores[0] == pytest.approx(0.72)
    assert found.class_ids.tolist() == [41]


def test_yolox_refuses_rows_that_do_not_match_the_grid() -> None:
    with pytest.raises(ValueError, match="3549 anchors"):
        decode_yolox(np.zeros((3000, 85), np.float32), (416, 416), C, 0.3)
    with pytest.raises(ValueError, match=r"\(N, 85\)"):
        decode_yolox(np.zeros((3549, 84), np.float32), (416, 416), C, 0.3)


def test_yolox_ignores_non_finite_rows() -> None:
    out = np.zeros((3549, 85), np.float32)
    out[0, :4] = [np.nan, 0, 0, 0]
    out[0, 4], out[0, 5] = 1.0, 1.0
    out[1, 2:4] = [1e9, 1e9]  # exp overflow is capped, not infinite
    out[1, 4], out[1, 5] = 1.0, 1.0
    found = decode_yolox(out, (416, 416), C, 0.3)
    assert len(found) == 1 and np.isfinite(found.boxes).all()


def test_yolov5_rows_are_centre_size_in_input_pixels() -> None:
    n = 3 * yolox_anchor_count((640, 640))  # 25 200
    out = np.zeros((n, 5 + C), np.float32)
    out[:, :4] = [320, 320, 10, 10]
    out[100] = 0
    out[100, :4] = [100, 200, 40, 60]
    out[100, 4], out[100, 5 + 62] = 0.95, 0.9  # tv
    out[200, :4] = [400, 300, 20, 20]
    out[200, 4], out[200, 5 + 0], out[200, 5 + 1] = 0.5, 0.4, 0.6  # 0.3: below 0.35
    found = decode_yolov5(out, C, 0.35)
    assert len(found) == 1
    np.testing.assert_allclose(found.boxes[0], [80, 170, 120, 230])
    assert found.scores[0] == pytest.approx(0.855)
    assert found.class_ids.tolist() == [62]


@pytest.mark.parametrize("transposed", [False, True])
def test_yolov8_columns_have_no_objectness(transposed: bool) -> None:
    out = np.zeros((4 + C, 8400), np.float32)
    out[:4, 17] = [300, 200, 100, 50]
    out[4 + 56, 17] = 0.7  # chair
    out[4 + 57, 17] = 0.2
    out[:4, 18] = [10, 10, 4, 4]
    out[4 + 3, 18] = 0.34  # below the threshold
    found = decode_yolov8(out.T if transposed else out, C, 0.35)
    assert len(found) == 1
    np.testing.assert_allclose(found.boxes[0], [250, 175, 350, 225])
    assert found.scores[0] == pytest.approx(0.7)
    assert found.class_ids.tolist() == [56]


def test_yolov8_refuses_other_shapes() -> None:
    with pytest.raises(ValueError, match="YOLOv8"):
        decode_yolov8(np.zeros((85, 8400), np.float32), C, 0.3)


def test_fastestdet_cells_offsets_and_sizes() -> None:
    out = np.zeros((5 + C, 22, 22), np.float32)
    out[3:5] = -20.0  # sigmoid ~ 0: tiny boxes elsewhere
    v, u = 4, 11
    out[0, v, u] = 0.81
    out[1, v, u] = math.atanh(0.5)
    out[2, v, u] = math.atanh(-0.25)
    out[3, v, u] = _logit(0.2)
    out[4, v, u] = _logit(0.5)
    out[5 + 41, v, u] = 0.6
    out[0, 0, 0], out[5 + 2, 0, 0] = 0.2, 0.2  # score 0.2: below
    found = decode_fastestdet(out, (352, 352), C, 0.35)
    assert len(found) == 1
    cu, cv = (u + 0.5) / 22 * 352, (v - 0.25) / 22 * 352
    w, h = 0.2 * 352, 0.5 * 352
    np.testing.assert_allclose(found.boxes[0], [cu - w / 2, cv - h / 2, cu + w / 2,
                                                cv + h / 2], rtol=1e-5)
    assert found.scores[0] == pytest.approx(0.81**0.6 * 0.6**0.4, rel=1e-5)
    assert found.class_ids.tolist() == [41]


def test_fastestdet_refuses_other_shapes() -> None:
    with pytest.raises(ValueError, match="FastestDet"):
        decode_fastestdet(np.zeros((84, 22, 22), np.float32), (352, 352), C, 0.3)
