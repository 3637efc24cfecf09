"""Where an image goes inside a detector's input, and boxes back to the image's pixels.

Pure geometry on numpy arrays. Pixel coordinates are continuous: pixel (u, v) covers
[u, u + 1) × [v, v + 1), so an image of width W spans u ∈ [0, W]. A placement maps
image coordinates to input coordinates by ``u_input = u_image · scale_u + pad_u`` (and
likewise v); boxes are ``[u_min, v_min, u_max, v_max]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class Fit(StrEnum):
    """How an image is fitted into the model's input."""

    TOP_LEFT = "top-left"  # aspect kept, resized image in the top-left corner (YOLOX)
    CENTRED = "centred"  # aspect kept, resized image centred (YOLOv5, YOLOv8)
    STRETCH = "stretch"  # resized to the input size, aspect not kept (FastestDet)


@dataclass(frozen=True, slots=True)
class Placement:
    """An image of ``image_hw`` resized to ``resized_hw`` at ``(pad_v, pad_u)`` of an input
    of ``input_hw`` (all (height, width) in pixels). The rest of the input is fill."""

    image_hw: tuple[int, int]
    input_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    pad_v: int
    pad_u: int

    @property
    def scale_u(self) -> float:
        return self.resized_hw[1] / self.image_hw[1]

    @property
    def scale_v(self) -> float:
        return self.resized_hw[0] / self.image_hw[0]


def place(image_hw: tuple[int, int], input_hw: tuple[int, int], fit: Fit) -> Placement:
    """The placement of an image of ``image_hw`` in an input of ``input_hw`` for ``fit``.

    Letterboxing scales by ``r = min(H_in / H, W_in / W)`` and rounds the resized size down
    (never past the input); a centred image gets the odd pixel of padding at the bottom
    and right.
    """
    height, width = image_hw
    in_h, in_w = input_hw
    if min(height, width, in_h, in_w) <= 0:
        raise ValueError(f"sizes must be positive, got image {image_hw} and input {input_hw}")
    if fit is Fit.STRETCH:
        return Placement(image_hw, input_hw, (in_h, in_w), 0, 0)
    r = min(in_h / height, in_w / width)
    resized = (min(in_h, max(1, int(height * r))), min(in_w, max(1, int(width * r))))
    if fit is Fit.TOP_LEFT:
        return Placement(image_hw, input_hw, resized, 0, 0)
    return Placement(image_hw, input_hw, resized, (in_h - resized[0]) // 2,
                     (in_w - resized[1]) // 2)


def boxes_to_image(boxes: np.ndarray, placement: Placement) -> np.ndarray:
    """Boxes (n, 4) ``[u_min, v_min, u_max, v_max]`` in input pixels to image pixels, clipped
    to the image ([0, W] × [0, H]); float32."""
    out = np.array(boxes, dtype=np.float32, copy=True).reshape(-1, 4)
    out[:, 0::2] -= placement.pad_u
    out[:, 1::2] -= placement.pad_v
    out[:, 0::2] /= placement.scale_u
    out[:, 1::2] /= placement.scale_v
    height, width = placement.image_hw
    np.clip(out[:, 0::2], 0.0, width, out=out[:, 0::2])
    np.clip(out[:, 1::2], 0.0, height, out=out[:, 1::2])
    return out


def boxes_to_input(boxes: np.ndarray, placement: Placement) -> np.ndarray:
    """Boxes (n, 4) in image pixels to input pixels (the inverse of ``boxes_to_image`` for
    boxes inside the image); float64."""
    out = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 4)
    out[:, 0::2] = out[:, 0::2] * placement.scale_u + placement.pad_u
    out[:, 1::2] = out[:, 1::2] * placement.scale_v + placement.pad_v
    return out
