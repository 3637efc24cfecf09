"""app.memory: with the allocator tuned, a buffer above its threshold (a 640x480 float64
depth frame is 2.4 MB) comes from its own mapping (returned when freed) even after a
bigger one was freed, which by default raises glibc's mmap threshold and sends the next
such buffers to the heap, which keeps them."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys

import pytest

PROBE = """
import ctypes, sys
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks",
                "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "tuned":
    from app.memory import tune_allocator
    tune_allocator()
import numpy as np
big = np.ones(8 << 20, np.uint8)
del big
before = libc.mallinfo2().hblkhd
frame = np.ones(3 << 20, np.uint8)
print(libc.mallinfo2().hblkhd - before)
"""


def _mapped_bytes(mode: str) -> int:
    env = {k: v for k, v in os.environ.items()
           if k not in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_ARENA_MAX")}
    out = subprocess.run([sys.executable, "-c", PROBE, mode], check=True, env=env,
                         capture_output=True, text=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not hasattr(ctypes.CDLL(None), "mallinfo2"),
                    reason="not glibc ≥ 2.33: app.memory does nothing there")
def test_a_frame_sized_buffer_is_mapped_once_the_allocator_is_tuned() -> None:
    assert _mapped_bytes("plain") == 0  # glibc's default, after an 8 MiB block was freed
    assert _mapped_bytes("tuned") >= 3 << 20
