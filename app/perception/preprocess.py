"""Writing an image into one slot of a model's input batch."""

from __future__ import annotations

import numpy as np
from PIL import Image

from app.perception.images import Decoded, resized
from app.perception.layouts import InputSpec
from app.perception.letterbox import Fit, Placement, place

Source = Image.Image | np.ndarray | Decoded


def image_hw(image: Source) -> tuple[int, int]:
    """(height, width) of an image; of a decoded file, its stored size."""
    if isinstance(image, Decoded):
        return image.stored_hw
    if isinstance(image, np.ndarray):
        return int(image.shape[0]), int(image.shape[1])
    return image.height, image.width


def fill_input(slot: np.ndarray, image: Source, spec: InputSpec) -> Placement:
    """Write ``image`` into ``slot`` (3, H, W) float32 as ``spec`` says and return where it
    went (for a ``Decoded`` file, from its stored size, whatever scale it was decoded at).
    A Pillow image is RGB (``open_image``), an array BGR (``decode_image``, OpenCV); the
    slot gets the order the model wants, pixel values times ``spec.scale``, padding
    ``spec.fill · spec.scale``."""
    image_rgb = not isinstance(image, np.ndarray)
    placement = place(image_hw(image), (slot.shape[1], slot.shape[2]), spec.fit)
    pixels = resized(image.image if isinstance(image, Decoded) else image,
                     placement.resized_hw)
    chw = pixels.transpose(2, 0, 1)
    if image_rgb != spec.rgb:
        chw = chw[::-1]
    height, width = placement.resized_hw
    top, left = placement.pad_v, placement.pad_u
    if spec.fit is not Fit.STRETCH:
        fill = spec.fill * spec.scale
        slot[:, :top, :] = fill
        slot[:, top + height:, :] = fill
        slot[:, top:top + height, :left] = fill
        slot[:, top:top + height, left + width:] = fill
    region = slot[:, top:top + height, left:left + width]
    if spec.scale == 1.0:
        region[...] = chw
    else:
        np.multiply(chw, np.float32(spec.scale), out=region)
    return placement
