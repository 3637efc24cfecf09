"""The one place that imports open3d, so a missing wheel or system library gives one
clear message instead of a bare ``ImportError``/``OSError`` deep in a worker."""

from __future__ import annotations

import functools
from types import ModuleType


class GeometryUnavailable(RuntimeError):
    """open3d cannot be imported: geometric change detection is unavailable."""


@functools.cache
def open3d() -> ModuleType:
    """The imported ``open3d`` module, or ``GeometryUnavailable`` saying what to install.

    The wheel is the pip package ``open3d-cpu``; on Debian it also needs the system
    library ``libusb-1.0-0`` (without it the import fails with an error naming
    ``libusb-1.0.so.0``).
    """
    try:
        import open3d as o3d
    except (ImportError, OSError) as error:
        hint = ("install the Debian library libusb-1.0-0 (apt-get install libusb-1.0-0)"
                if "libusb" in str(error) else
                "install the pip package open3d-cpu (pip install 'open3d-cpu>=0.19,<0.21') "
                "and, on Debian, the library libusb-1.0-0")
        raise GeometryUnavailable(f"open3d cannot be imported ({error}): {hint}") from error
    return o3d
