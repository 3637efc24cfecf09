"""Detector output layouts: what each expects as input, and recognising one from shapes.

Pure: works on shapes (tuples of ints), never on a model file.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from app.perception.decoders import YOLOX_STRIDES, yolox_anchor_count
from app.perception.errors import ModelError
from app.perception.letterbox import Fit


class Layout(StrEnum):
    """A detector family's output layout (decoders.py describes each)."""

    YOLOX = "yolox"
    YOLOV5 = "yolov5"
    YOLOV8 = "yolov8"
    FASTESTDET = "fastestdet"


@dataclass(frozen=True, slots=True)
class InputSpec:
    """How a layout's models take an image: fitting, fill value of the padding (in 0-255
    pixel units), channel order, and the factor from 0-255 pixel values to input values."""

    fit: Fit
    fill: int
    rgb: bool
    scale: float


INPUT_SPECS: dict[Layout, InputSpec] = {
    Layout.YOLOX: InputSpec(Fit.TOP_LEFT, 114, rgb=False, scale=1.0),
    Layout.YOLOV5: InputSpec(Fit.CENTRED, 114, rgb=True, scale=1 / 255),
    Layout.YOLOV8: InputSpec(Fit.CENTRED, 114, rgb=True, scale=1 / 255),
    Layout.FASTESTDET: InputSpec(Fit.STRETCH, 0, rgb=False, scale=1 / 255),
}

# YOLOv5 has three anchors per cell; its P6 models add a stride-64 level
_YOLOV5_STRIDES = ((8, 16, 32), (8, 16, 32, 64))


def parse_layout(name: str | Layout | None) -> Layout | None:
    """``"auto"`` (or None) → None, else the named layout; ModelError names the choices."""
    if name is None or isinstance(name, Layout):
        return name
    cleaned = name.strip().lower()
    if cleaned in ("", "auto"):
        return None
    try:
        return Layout(cleaned)
    except ValueError:
        choices = ", ".join(["auto", *(layout.value for layout in Layout)])
        raise ModelError(f"unknown detector layout {name!r} (one of {choices})") from None


def detect_layout(input_hw: tuple[int, int], output_shape: Sequence[int],
                  num_classes: int) -> Layout:
    """The layout of a model whose (concrete) output for one image of ``input_hw`` has
    ``output_shape``, batch dimension included.

    - (1, 5 + C, H, W): FastestDet;
    - (1, 4 + C, N) or (1, N, 4 + C): YOLOv8;
    - (1, N, 5 + C): YOLOX when N is one anchor per cell of strides 8, 16, 32, YOLOv5 when
      N is three per cell (strides 8-32, or 8-64 for P6 models).

    Anything else is a ModelError that suggests ``OBJMAP_DETECTOR_LAYOUT``.
    """
    shape = tuple(int(d) for d in output_shape)
    hint = (f"output {list(shape)} for an input of {input_hw[0]}×{input_hw[1]} and "
            f"{num_classes} classes")
    if len(shape) == 4 and shape[1] == 5 + num_classes:
        return Layout.FASTESTDET
    if len(shape) == 3:
        _, a, b = shape
        if (a == 4 + num_classes and b != 5 + num_classes) or b == 4 + num_classes:
            return Layout.YOLOV8
        if b == 5 + num_classes:
            if a == yolox_anchor_count(input_hw, YOLOX_STRIDES):
                return Layout.YOLOX
            if any(a == 3 * yolox_anchor_count(input_hw, s) for s in _YOLOV5_STRIDES):
                return Layout.YOLOV5
            raise ModelError(f"cannot tell YOLOX from YOLOv5 rows: {hint} (N matches neither "
                             "grid); set OBJMAP_DETECTOR_LAYOUT")
    raise ModelError(f"unrecognised detector output layout: {hint}; supported: "
                     f"{', '.join(layout.value for layout in Layout)} "
                     "(set OBJMAP_DETECTOR_LAYOUT to force one)")
