"""Recognising a detector's layout from its shapes (app/perception/layouts.py)."""

from __future__ import annotations

import pytest

from app.perception.errors import ModelError
from app.perception.layouts import INPUT_SPECS, Layout, detect_layout, parse_layout
from app.perception.letterbox import Fit


@pytest.mark.parametrize(("input_hw", "output", "layout"), [
    ((416, 416), (1, 3549, 85), Layout.YOLOX),  # yolox_nano.onnx
    ((640, 640), (1, 8400, 85), Layout.YOLOX),  # yolox_s at 640
    ((352, 352), (1, 85, 22, 22), Layout.FASTESTDET),  # FastestDet.onnx
    ((640, 640), (1, 25200, 85), Layout.YOLOV5),  # yolov5s export
    ((1280, 1280), (1, 3 * (160**2 + 80**2 + 40**2 + 20**2), 85), Layout.YOLOV5),  # P6
    ((640, 640), (1, 84, 8400), Layout.YOLOV8),  # yolov8n export
    ((640, 640), (1, 8400, 84), Layout.YOLOV8),  # transposed
    ((416, 416), (4, 3549, 85), Layout.YOLOX),  # batch of four
])
def test_layouts_of_common_exports(input_hw: tuple[int, int], output: tuple[int, ...],
                                   layout: Layout) -> None:
    assert detect_layout(input_hw, output, 80) is layout


def test_rows_that_fit_neither_grid_ask_for_the_setting() -> None:
    with pytest.raises(ModelError, match="OBJMAP_DETECTOR_LAYOUT"):
        detect_layout((640, 640), (1, 1000, 85), 80)


@pytest.mark.parametrize("output", [(1, 100, 6), (1, 1000), (1, 2, 3, 4, 5), (1, 90, 20, 20)])
def test_unknown_layouts_name_the_shape(output: tuple[int, ...]) -> None:
    with pytest.raises(ModelError, match=r"unrecognised detector output layout: output \["):
        detect_layout((640, 640), output, 80)


def test_class_count_comes_from_the_labels() -> None:
    assert detect_layout((640, 640), (1, 24, 8400), 20) is Layout.YOLOV8


def test_parse_layout() -> None:
    assert parse_layout("auto") is None
    assert parse_layout(None) is None
    assert parse_layout(" YOLOv8 ") is Layout.YOLOV8
    assert parse_layout(Layout.YOLOX) is Layout.YOLOX
    with pytest.raises(ModelError, match="one of auto, yolox, yolov5, yolov8, fastestdet"):
        parse_layout("ssd")


def test_input_conventions_of_each_family() -> None:
    yolox, v5 = INPUT_SPECS[Layout.YOLOX], INPUT_SPECS[Layout.YOLOV5]
    assert (yolox.fit, yolox.fill, yolox.rgb, yolox.scale) == (Fit.TOP_LEFT, 114, False, 1.0)
    assert (v5.fit, v5.fill, v5.rgb, v5.scale) == (Fit.CENTRED, 114, True, 1 / 255)
    assert INPUT_SPECS[Layout.FASTESTDET].fit is Fit.STRETCH
    assert not INPUT_SPECS[Layout.FASTESTDET].rgb
