"""Frame-sized buffers reused between frames instead of mapped afresh: for the node and the
bag tools, set once at the start of the process.

Why: a 1280x966 frame makes several buffers of 1-4 MB a frame (the message's data, the BGR
copy, the masked image, the messages out). glibc's malloc serves a request above its mmap
threshold with a fresh ``mmap``, whose pages fault in one by one on first touch and are
unmapped again on ``free``; its dynamic threshold does not keep up when several sizes come and
go. Measured in the node over DDS (``benchmarks/bench_routes.py``, docs/speed.md): the masked
image route took about 3,500 minor page faults a frame, a third of its CPU time; a bare rclpy
receiver of these frames pays 12 ms a frame of it, against 3 ms with the heap reused.

With a fixed threshold of 32 MB (glibc's own ceiling on 64-bit: a 4K BGR frame fits) such
buffers come from the heap and their pages are reused, and the heap is given back to the
system only when more than TRIM_THRESHOLD lies free at its top. The cost is memory the process
keeps between frames: a few frames' worth at most, since the same sizes come back each frame.
Other C libraries (musl) have no ``mallopt``; there nothing changes. ``SKY_FILTER_ALLOCATOR=
default`` in the environment leaves the allocator as it is (a process that preloads another
allocator, or a measurement of what the setting buys: ``benchmarks/bench_routes.py
--allocator default``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading

#: glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: requests up to this size come from the heap (glibc's maximum on 64-bit)
MMAP_THRESHOLD = 32 * 1024 * 1024
#: free memory at the top of a heap kept for the next frames before it is returned
TRIM_THRESHOLD = 128 * 1024 * 1024

#: the environment variable that opts out
ENVIRONMENT = "SKY_FILTER_ALLOCATOR"

_lock = threading.Lock()
_state: str | None = None


def reuse_frame_buffers() -> str:
    """Set the allocator of this process to keep frame-sized buffers (once; later calls
    only repeat the outcome). Returns what was done, for the start-up log."""
    global _state
    with _lock:
        if _state is None:
            _state = _apply()
        return _state


def _apply() -> str:
    if os.environ.get(ENVIRONMENT, "").strip().lower() == "default":
        return f"allocator unchanged ({ENVIRONMENT}=default)"
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return "allocator unchanged (no mallopt in this C library)"
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    if mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) != 1 or \
            mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) != 1:
        return "allocator unchanged (mallopt refused the thresholds)"
    return (f"frame buffers up to {MMAP_THRESHOLD >> 20} MB reused from the heap "
            f"(glibc mallopt)")
