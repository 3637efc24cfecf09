"""The process's heap under big numpy and open3d buffers (issue 3 item 8: bounded memory).

glibc serves an allocation of at least its mmap threshold from a fresh mapping, returned
to the system when freed, and smaller ones from its heap, which keeps what it frees. The
threshold starts at 128 KiB and rises, up to 32 MiB, each time a mapped block is freed;
after the first freed depth frame, the frame-sized arrays of the next steps are carved
from the heap and stay there. ``tune_allocator`` pins the threshold (and caps the number
of per-thread heaps) so that big buffers keep coming from mappings, and
``release_memory`` trims the heap between the steps of a job. On a 2 GB RGB-D bundle
the server's peak went from 300.7 to 281.0 MB with the threshold pinned at 256 KiB (an
RSS trace of ``app.bench_memory``'s bundle; the README's "Benchmarks" has the bench's own
figures). A fresh mapping costs a page fault per 4 KiB touched, though, and every diff
reads two map snapshots (1.2 MB each for 10 000 objects) into fresh buffers: at 256 KiB
an uncached diff over HTTP took 9.9-12.3 ms, at 2 MiB 7.9-9.2 ms (six runs each, same
tree and database). The threshold is 2 MiB: a snapshot of up to about 16 000 objects and
a 640x480 float32 frame come from the heap, and the same bench's processing peak was
286.2 MB at 256 KiB and 289.4 MB at 2 MiB (goal 300). Elsewhere than glibc both do
nothing; a ``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_`` or
``MALLOC_ARENA_MAX`` in the environment is the operator's choice and is left alone.
"""

from __future__ import annotations

import ctypes
import os

MMAP_THRESHOLD = 2 * 1024 * 1024
"""Bytes: allocations this large or larger get their own mapping."""
ARENAS = 2
"""Per-thread heaps at most (the worker, the API's thread pool)."""
TRIM_THRESHOLD = 64 * 1024 * 1024
"""Bytes: free memory at the heap's top that ``free`` gives back by itself. Pinning the
mmap threshold also pins this one at its 128 KiB start, and the heap was then trimmed and
faulted in again all the time (a review measured a 5 000-object ``diff_rows`` at 0.27 ms
instead of 0.17); ``release_memory`` trims between steps anyway."""
_M_TRIM_THRESHOLD = -1  # mallopt parameters, glibc's malloc.h
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8

try:
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None)
except OSError:  # no C library to ask
    _LIBC = None


def tune_allocator() -> None:
    """Pin glibc's mmap threshold at ``MMAP_THRESHOLD``, its trim threshold at
    ``TRIM_THRESHOLD`` and its heaps at ``ARENAS`` (once per process is enough; calling
    again changes nothing)."""
    mallopt = getattr(_LIBC, "mallopt", None)
    if mallopt is None:
        return
    if "MALLOC_MMAP_THRESHOLD_" not in os.environ:
        mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    if "MALLOC_ARENA_MAX" not in os.environ:
        mallopt(_M_ARENA_MAX, ARENAS)


def release_memory() -> None:
    """Return the heap's free pages to the OS (glibc's ``malloc_trim``; nothing elsewhere).

    The steps of a big RGB-D session free hundreds of MB of numpy and open3d buffers, and
    glibc keeps much of it mapped: trimmed between the steps and after a job, the next
    step starts from the live data, and an idle server does not hold a past session's
    peak. Costs a few milliseconds.
    """
    trim = getattr(_LIBC, "malloc_trim", None)
    if trim is not None:
        trim(0)
