"""Errors of the detector, one family for the service to map onto problem documents.

- ``ModelError``: the configured model cannot be used (no path set, a missing file, not an
  ONNX model, an output layout that is not recognised). A configuration fault of the
  server, not of the upload: a 500 (or refusing detection requests at upload with a 422
  that says no usable detector is configured).
- ``ImageError``: the bytes of one frame's image are not a decodable image, or an array is
  not an 8-bit colour image. A fault of the upload: a 422 naming the frame's ``rgb`` field.
"""

from __future__ import annotations


class PerceptionError(Exception):
    """Base of every error raised by ``app.perception``."""


class ModelError(PerceptionError):
    """The detector model cannot be loaded or its layout is not understood."""


class ImageError(PerceptionError, ValueError):
    """An image that cannot be decoded, or an array that is not an HxWx3 uint8 image.
    ``index``: the position of the image in the sequence given to the detector, when
    known (so the caller can name ``frames[i].rgb``)."""

    def __init__(self, message: str, index: int | None = None) -> None:
        super().__init__(message)
        self.index = index
