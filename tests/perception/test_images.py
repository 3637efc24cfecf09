"""Decoding frames' image files (app/perception/images.py)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.perception.errors import ImageError
from app.perception.images import check_image, decode, decode_image, open_image


def _encoded(image: Image.Image, fmt: str) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt)
    return buffer.getvalue()


def _colour_bars() -> Image.Image:
    pixels = np.zeros((32, 48, 3), np.uint8)
    pixels[:, :16, 0] = 255  # red
    pixels[:, 16:32, 1] = 255  # green
    pixels[:, 32:, 2] = 255  # blue
    return Image.fromarray(pixels)


def test_png_decodes_to_bgr() -> None:
    bgr = decode_image(_encoded(_colour_bars(), "PNG"))
    assert bgr.shape == (32, 48, 3) and bgr.dtype == np.uint8
    assert bgr[0, 0].tolist() == [0, 0, 255]  # red, in BGR
    assert bgr[0, 40].tolist() == [255, 0, 0]
    assert bgr.flags.c_contiguous


def test_jpeg_and_grey_and_palette_images_become_rgb() -> None:
    assert open_image(_encoded(_colour_bars(), "JPEG")).mode == "RGB"
    grey = Image.fromarray(np.full((8, 8), 77, np.uint8))
    assert decode_image(_encoded(grey, "PNG"))[3, 3].tolist() == [77, 77, 77]
    palette = _colour_bars().convert("P")
    assert decode_image(_encoded(palette, "PNG"))[0, 0].tolist() == [0, 0, 255]
    rgba = _colour_bars().convert("RGBA")
    assert decode_image(_encoded(rgba, "PNG")).shape == (32, 48, 3)


def test_corrupt_and_truncated_files_are_image_errors() -> None:
    with pytest.raises(ImageError, match="not a decodable image"):
        open_image(b"this is not an image")
    jpeg = _encoded(_colour_bars(), "JPEG")
    with pytest.raises(ImageError, match="not a decodable image"):
        open_image(jpeg[: len(jpeg) // 2])
    with pytest.raises(ImageError):
        open_image(b"")


def test_a_depth_png_is_not_a_colour_image() -> None:
    depth = Image.fromarray(np.full((8, 8), 1500, np.uint16))
    with pytest.raises(ImageError, match="depth image"):
        open_image(_encoded(depth, "PNG"))


def test_pixel_limit() -> None:
    with pytest.raises(ImageError, match="larger than the limit of 1,000 pixels"):
        open_image(_encoded(_colour_bars(), "PNG"), max_pixels=1000)


def test_check_image_names_what_it_got() -> None:
    image = np.zeros((2, 2, 3), np.uint8)
    assert check_image(image) is image
    with pytest.raises(ImageError, match=r"images\[3\] must be .* got float64 array of shape "
                                         r"\(2, 2, 3\)") as info:
        check_image(np.zeros((2, 2, 3)), "images[3]", index=3)
    assert info.value.index == 3
    with pytest.raises(ImageError, match="got bytes"):
        check_image(b"x")  # type: ignore[arg-type]
    with pytest.raises(ImageError):
        check_image(np.zeros((0, 2, 3), np.uint8))
    with pytest.raises(ImageError):
        check_image(np.zeros((2, 2), np.uint8))


def test_a_large_jpeg_is_decoded_at_a_reduced_scale() -> None:
    big = Image.fromarray(np.random.default_rng(1).integers(0, 256, (960, 1280, 3), np.uint8))
    jpeg = _encoded(big, "JPEG")
    asked: list[tuple[int, int]] = []

    def to_yolox(stored_hw: tuple[int, int]) -> tuple[int, int]:
        asked.append(stored_hw)
        return (312, 416)

    decoded = decode(jpeg, shrink_to=to_yolox)
    assert asked == [(960, 1280)]
    assert decoded.stored_hw == (960, 1280)
    assert decoded.image.size == (640, 480)  # 1/2: 1/4 would be below 416 × 312
    assert decode(jpeg, shrink_to=lambda hw: (100, 100)).image.size == (160, 120)  # 1/8
    assert decode(jpeg, shrink_to=lambda hw: (600, 800)).image.size == (1280, 960)
    assert decode(jpeg).image.size == (1280, 960)
    png = decode(_encoded(big, "PNG"), shrink_to=to_yolox)  # only JPEG has DCT scaling
    assert png.image.size == (1280, 960) and png.stored_hw == (960, 1280)
