"""Pause Python's cyclic garbage collector around bulk work.

Parsing and validating a manifest of 50 000 detections allocates millions of small,
acyclic objects; the collector then runs dozens of full passes over them, which measured
more than half of the ingest time. Reference counting frees them all the same. The pause
is counted, so overlapping pauses from several threads end only when the last one does.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_lock = threading.Lock()
_depth = 0


@contextmanager
def collector_paused() -> Iterator[None]:
    global _depth
    with _lock:
        if _depth == 0 and gc.isenabled():
            gc.disable()
            _depth = 1
        elif _depth:
            _depth += 1
    try:
        yield
    finally:
        with _lock:
            if _depth:
                _depth -= 1
                if _depth == 0:
                    gc.enable()
