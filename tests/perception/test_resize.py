"""OpenCV-style bilinear resizing (app/perception/resize.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.perception.resize import resize_bilinear


def _reference(image: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """Bilinear sampling at the output pixels' centres in float64, as OpenCV documents it."""
    def axis(n_out: int, n_in: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0, n_in - 1)
        first = np.floor(x).astype(int)
        return first, np.minimum(first + 1, n_in - 1), x - first

    v0, v1, fv = axis(size_hw[0], image.shape[0])
    u0, u1, fu = axis(size_hw[1], image.shape[1])
    a = image.astype(np.float64)
    rows = a[v0] * (1 - fv)[:, None, None] + a[v1] * fv[:, None, None]
    out = rows[:, u0] * (1 - fu)[None, :, None] + rows[:, u1] * fu[None, :, None]
    return np.rint(out)


@pytest.mark.parametrize(("source", "target"), [
    ((480, 640), (312, 416)), ((480, 640), (352, 352)), ((335, 500), (416, 416)),
    ((7, 5), (30, 21)), ((1, 1), (4, 4)), ((100, 3), (1, 1)),
])
def test_within_one_grey_level_of_the_definition(source: tuple[int, int],
                                                 target: tuple[int, int]) -> None:
    image = np.random.default_rng(5).integers(0, 256, (*source, 3), dtype=np.uint8)
    out = resize_bilinear(image, target)
    assert out.shape == (*target, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(int) - _reference(image, target)).max() <= 1


def test_flat_colours_stay_flat_and_channels_stay_apart() -> None:
    image = np.zeros((48, 64, 3), np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = 10, 200, 255
    out = resize_bilinear(image, (31, 41))
    assert (out[..., 0] == 10).all() and (out[..., 1] == 200).all()
    assert (out[..., 2] == 255).all()


def test_same_size_is_the_image_itself() -> None:
    image = np.zeros((4, 4, 3), np.uint8)
    assert resize_bilinear(image, (4, 4)) is image


def test_refuses_other_arrays() -> None:
    with pytest.raises(ValueError, match="uint8"):
        resize_bilinear(np.zeros((4, 4, 3), np.float32), (2, 2))
    with pytest.raises(ValueError, match="positive"):
        resize_bilinear(np.zeros((4, 4, 3), np.uint8), (0, 2))
