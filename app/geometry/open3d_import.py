"""The one place that imports open3d, so a missing wheel or system library gives one
clear message instead of a bare ``ImportError``/``OSError`` deep in a worker.

Only open3d's compiled core is loaded (``open3d.pybind``: ``core``, ``geometry``, ``t``,
``pipelines``, ``io``, ``utility``, all that the service uses). ``import open3d`` would
also import ``open3d.visualization``, whose Plotly/Dash viewer costs the worker about
23 MB of memory for nothing (issue 3 item 8's memory goal). The extension is the real
one, registered under its real name, so a later ``import open3d`` (the tests' renderer)
runs the package as usual and reuses it; where the package does not ship it as
``open3d/pybind*.so``, the whole package is imported instead.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

_CORE = "open3d.pybind"


class GeometryUnavailable(RuntimeError):
    """open3d cannot be imported: geometric change detection is unavailable."""


@functools.cache
def open3d() -> ModuleType:
    """open3d's compiled module (``o3d.core``, ``o3d.t.geometry``, … as in ``import
    open3d as o3d``), or ``GeometryUnavailable`` saying what to install.

    The wheel is the pip package ``open3d-cpu``; on Debian it also needs the system
    library ``libusb-1.0-0`` (without it the import fails with an error naming
    ``libusb-1.0.so.0``).
    """
    try:
        return _load()
    except (ImportError, OSError) as error:
        hint = ("install the Debian library libusb-1.0-0 (apt-get install libusb-1.0-0)"
                if "libusb" in str(error) else
                "install the pip package open3d-cpu (pip install 'open3d-cpu>=0.19,<0.21') "
                "and, on Debian, the library libusb-1.0-0")
        raise GeometryUnavailable(f"open3d cannot be imported ({error}): {hint}") from error


def _load() -> ModuleType:
    """``open3d.pybind`` loaded without the package's ``__init__`` (see the module
    docstring), or the package itself when it is already imported or laid out otherwise."""
    for name in ("open3d", _CORE):
        if name in sys.modules:
            return sys.modules[name]
    spec = importlib.util.find_spec("open3d")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("No module named 'open3d'")
    folder = Path(next(iter(spec.submodule_search_locations)))
    found = [folder / f"pybind{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES
             if (folder / f"pybind{suffix}").is_file()]
    if not found:
        import open3d as o3d

        return o3d
    os.environ["TCM_ENABLE"] = "1"  # what open3d's __init__ sets before loading it
    loader = importlib.machinery.ExtensionFileLoader(_CORE, str(found[0]))
    core_spec = importlib.util.spec_from_file_location(_CORE, found[0], loader=loader)
    assert core_spec is not None
    module = importlib.util.module_from_spec(core_spec)
    sys.modules[_CORE] = module
    try:
        loader.exec_module(module)
    except BaseException:
        del sys.modules[_CORE]
        raise
    return module
