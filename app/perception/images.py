"""Image decoding and resizing (Pillow), at the rim of the detector.

Arrays are (H, W, 3) uint8. ``decode_image`` gives OpenCV's BGR order, the order of
``Detector.detect``; inside the pipeline an image stays a Pillow image in RGB until it
is written into the model's input, which picks the channel order the model wants.
EXIF orientation is not applied: a robot's intrinsics and depth refer to the pixels as
stored.
"""

from __future__ import annotations

import io
import struct
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from PIL import Image

from app.perception.errors import ImageError
from app.perception.resize import resize_bilinear

# The largest image accepted (pixels): 8K UHD is 33 Mpx; a decompression bomb is far more
MAX_PIXELS = 64_000_000

_COLOUR_MODES = {"RGB", "RGBA", "RGBX", "L", "LA", "P", "PA", "CMYK", "YCbCr", "1"}


@dataclass(frozen=True, slots=True)
class Decoded:
    """A decoded image in RGB, and its size (height, width) as stored in the file:
    ``image`` is smaller when a JPEG was decoded at a reduced scale."""

    image: Image.Image
    stored_hw: tuple[int, int]


def decode(data: bytes, max_pixels: int = MAX_PIXELS,
           shrink_to: Callable[[tuple[int, int]], tuple[int, int]] | None = None) -> Decoded:
    """The image encoded in ``data`` (JPEG, PNG, ...), fully decoded, in RGB.

    ``shrink_to`` maps the stored (height, width) to the size the caller will resize the
    image to; a JPEG at least twice that size is then decoded at 1/2, 1/4 or 1/8 scale in
    libjpeg (its DCT scaling, never below that size), which costs a fraction of a full
    decode: a 1280 × 960 frame for a 416 × 416 detector decodes at 640 × 480.

    Raises ImageError for bytes that are not a complete image, more than ``max_pixels``
    pixels, or a mode that is not 8-bit colour or grey (a 16-bit depth PNG, for example).
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))
            width, height = image.size
            if width * height > max_pixels:
                raise ImageError(f"image of {width}×{height} pixels is larger than the "
                                 f"limit of {max_pixels:,} pixels")
            if image.mode not in _COLOUR_MODES:
                raise ImageError(f"not an 8-bit colour image (Pillow mode {image.mode}, "
                                 f"{image.format}); a depth image?")
            if shrink_to is not None and image.format == "JPEG":
                target_h, target_w = shrink_to((height, width))
                image.draft(image.mode, (target_w, target_h))
            image.load()
    except ImageError:
        raise
    except (OSError, SyntaxError, ValueError, EOFError, struct.error,
            Image.DecompressionBombError) as exc:
        raise ImageError(f"not a decodable image: {exc}") from exc
    return Decoded(image if image.mode == "RGB" else image.convert("RGB"), (height, width))


def open_image(data: bytes, max_pixels: int = MAX_PIXELS) -> Image.Image:
    """The image encoded in ``data`` (JPEG, PNG, ...), fully decoded at its stored size, in
    RGB; ImageError as ``decode``."""
    return decode(data, max_pixels).image


def decode_image(data: bytes, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """The image encoded in ``data`` as an (H, W, 3) uint8 array in BGR order."""
    rgb = np.asarray(open_image(data, max_pixels))
    return np.ascontiguousarray(rgb[..., ::-1])


def check_image(image: np.ndarray, where: str = "image", index: int | None = None
                ) -> np.ndarray:
    """``image`` if it is an (H, W, 3) uint8 array of at least one pixel, else ImageError."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
            or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        got = (f"{image.dtype} array of shape {image.shape}" if isinstance(image, np.ndarray)
               else type(image).__name__)
        raise ImageError(f"{where} must be an (H, W, 3) uint8 array, got {got}", index=index)
    return image


def resized(image: Image.Image | np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """``image`` resized to ``size_hw`` as an (h, w, 3) uint8 array, channels in the order
    they came (an array's BGR stays BGR), with OpenCV's bilinear sampling
    (``resize.resize_bilinear``)."""
    pixels = image if isinstance(image, np.ndarray) else np.asarray(image)
    return resize_bilinear(pixels, size_hw)
