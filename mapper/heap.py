"""The C heap between a long video's detection and its map: free memory handed back, and the allocator told
to keep it that way.

Why: glibc's allocator raises its mmap and trim thresholds as large blocks are freed (up to 32 and 64 MiB),
so after the detection of a long video it keeps tens of MiB of freed frames and refinement buffers in its
heaps, and whether the bundle adjustment's arrays (80 MiB at 10000 frames) reuse them or grow the heap
depends on the run: ``ram map`` on a 10000-frame video peaked at 323-398 MiB in eight runs of the same
command (``bench/bench_memory.py``'s sampling). With fixed thresholds from the start the peak was 318 MiB in
every run, but the 450-frame command took 0.08 s longer (detection's buffers trimmed and faulted in again);
set only once detection is over (as ``ram map`` does), 322-324 MiB in three runs, the peak now at the end of
detection, for 1-3 ms. Only on glibc (the symbols are looked up; elsewhere this does nothing).
"""

from __future__ import annotations

import ctypes

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3     # mallopt's parameters (malloc.h)
MMAP_BYTES = 4 * 2**20      # blocks this large are mapped afresh and unmapped when freed
TRIM_BYTES = 8 * 2**20      # free memory at a heap's top beyond this goes back to the system


def release_free_memory() -> bool:
    """Hand the C heap's free memory back to the system and fix the allocator's thresholds (module
    docstring); returns whether the C library had the calls."""
    try:
        libc = ctypes.CDLL(None)
        mallopt, trim = libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return False
    mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)
    mallopt(M_TRIM_THRESHOLD, TRIM_BYTES)
    trim(0)
    return True
