"""Host-memory allocator tuning for CPU training and encoding (glibc ``mallopt``).

A training step or an encode allocates and frees many large tensors (volumes, window values, conv
workspaces: 1–40 MB each). By default glibc serves every block above its mmap threshold (≤ 32 MB, adjusted
dynamically) with a fresh ``mmap`` and returns it with ``munmap`` when freed, so each such tensor is
page-faulted in again (the kernel zeroes every page) on every step: measured here, allocating and filling a
36 MB tensor took 20 ms this way and 6 ms from a reused heap, and a 64³ training step of 3D-DLP-VC spent
≈ 15 % of its CPU time in such faults. :func:`tune_malloc` keeps large blocks in the heap (no mmap for
allocations, no trimming of the heap's top), so freed memory is reused without faults. Peak RSS does not
grow (the peak is the same live set; measured 0.91 vs 0.93 GB at 64³ batch 2), but memory freed after the
peak stays with the process until it exits.

Process-wide and Linux/glibc only; a no-op elsewhere, or when ``DLP3D_MALLOC=default`` is set (to measure
or run with the system defaults). CUDA memory is unaffected (torch's caching allocator already reuses it).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["tune_malloc"]

_M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
_M_MMAP_MAX = -4
_done: bool | None = None


def tune_malloc() -> bool:
    """Applies the tuning once per process; returns whether it is in effect."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if not sys.platform.startswith("linux") or os.environ.get("DLP3D_MALLOC", "") == "default":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl): leave the allocator alone
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _done
