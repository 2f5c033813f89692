"""Process-wide allocator tuning for the numpy-heavy stages (render, decode, the run's tasks).

glibc serves every allocation above its mmap threshold (128 KiB at start, raised
dynamically only as large blocks are freed) with a fresh ``mmap``, so each new
frame-sized numpy array pays one page fault per 4 KiB page on first touch; on
the development VM a first-touch 33 MB copy cost 0.05 s against 0.009 s for a
warm one. Dask's workers make it worse: their ``MALLOC_TRIM_THRESHOLD_=65536``
environment turns the dynamic threshold off. :func:`tune_allocator` raises both
thresholds once per process so freed frame buffers are reused instead of
unmapped (peak memory stays mapped until the process ends: a CLI run or a
worker, not a long-lived service). ``render_frame`` calls it too, so a render
from Python pays no page faults per pass either (measured 2026-12-24 on a 2-core
AVX-512 EPYC, the glass table at 640x360, 16 spp, one worker: 82k minor faults
and 0.18 s of system time per frame before, 2.7k and 0.008 s after, 6-10 % less
CPU time per frame). ``scenesem bench --section allocator``
measures it against glibc's defaults in the same run.

Left alone when the allocator is not glibc's, or when the user set
``MALLOC_MMAP_THRESHOLD_`` or ``SCENESEM_MALLOC=system`` (the defaults stay).
"""

from __future__ import annotations

import ctypes
import os
import platform

#: glibc ``mallopt`` parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 1 << 28  # blocks above 256 MiB are still mapped one by one
TRIM_THRESHOLD = 1 << 30  # give memory back only when 1 GiB lies free at the top of the heap

_tuned: bool | None = None


def tune_allocator() -> bool:
    """Raise glibc's mmap and trim thresholds once per process; True when they were set."""
    global _tuned
    if _tuned is not None:
        return _tuned
    _tuned = False
    if os.environ.get("SCENESEM_MALLOC") == "system" or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    ok = libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
    _tuned = ok
    return ok
