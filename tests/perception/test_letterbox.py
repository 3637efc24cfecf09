"""Placement of an image in a detector's input, and boxes back (app/perception/letterbox.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.perception.letterbox import Fit, Placement, boxes_to_image, boxes_to_input, place


def test_top_left_letterbox_of_a_kitchen_frame_in_yolox_input() -> None:
    placement = place((480, 640), (416, 416), Fit.TOP_LEFT)
    assert placement == Placement((480, 640), (416, 416), (312, 416), 0, 0)
    assert placement.scale_u == pytest.approx(0.65)
    assert placement.scale_v == pytest.approx(0.65)


def test_centred_letterbox_pads_equally_with_the_odd_pixel_at_the_bottom() -> None:
    assert place((480, 640), (640, 640), Fit.CENTRED) == Placement(
        (480, 640), (640, 640), (480, 640), 80, 0)
    assert place((335, 500), (640, 640), Fit.CENTRED) == Placement(
        (335, 500), (640, 640), (428, 640), 106, 0)
    assert place((640, 301), (416, 416), Fit.CENTRED).pad_u == (416 - 195) // 2


def test_stretch_fills_the_input() -> None:
    placement = place((480, 640), (352, 352), Fit.STRETCH)
    assert placement.resized_hw == (352, 352)
    assert (placement.pad_v, placement.pad_u) == (0, 0)
    assert placement.scale_u == pytest.approx(0.55)
    assert placement.scale_v == pytest.approx(352 / 480)


@pytest.mark.parametrize("fit", list(Fit))
@pytest.mark.parametrize("image_hw", [(480, 640), (335, 500), (1080, 1920), (640, 480),
                                      (17, 3000)])
def test_boxes_round_trip_through_the_input(fit: Fit, image_hw: tuple[int, int]) -> None:
    rng = np.random.default_rng(7)
    height, width = image_hw
    corners = rng.uniform(0, 1, (50, 4)) * [width, height, width, height]
    boxes = np.concatenate([np.minimum(corners[:, :2], corners[:, 2:]),
                            np.maximum(corners[:, :2], corners[:, 2:])], axis=1)
    placement = place(image_hw, (416, 416), fit)
    inside = boxes_to_input(boxes, placement)
    assert inside.min() >= 0
    assert inside[:, 0::2].max() <= 416 and inside[:, 1::2].max() <= 416
    np.testing.assert_allclose(boxes_to_image(inside, placement), boxes, rtol=1e-5,
                               atol=1e-3)


def test_boxes_are_clipped_to_the_image() -> None:
    placement = place((480, 640), (640, 640), Fit.CENTRED)  # 80 px bands above and below
    boxes = np.array([[-10.0, 40.0, 700.0, 600.0], [10.0, 0.0, 20.0, 60.0]])
    out = boxes_to_image(boxes, placement)
    np.testing.assert_allclose(out, [[0, 0, 640, 480], [10, 0, 20, 0]])
    assert out.dtype == np.float32


def test_sizes_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        place((0, 640), (416, 416), Fit.TOP_LEFT)
