"""glibc's allocator keeping freed memory for the process's next allocations.

A warm call of adaptive MEgPC allocates and frees a few buffers of megabytes
each (the coefficient history of its slots, the result's coefficients). glibc
maps a block above its mmap threshold on its own and unmaps it when freed, and
gives back the free memory at the top of its heap past its trim threshold; its
defaults adapt both to the blocks freed, so whether a process keeps such
blocks depends on how its heap happens to lie. Where it does not, every call
faults each page of them in again (about 1.5 us a page on the machines of
`benchmarks/README.md`: 2500 pages, a third of a 10 ms call).

`import vehpc` therefore sets glibc's `M_MMAP_THRESHOLD` to `MMAP_THRESHOLD`
(blocks below it come from the heap) and `M_TRIM_THRESHOLD` to
`TRIM_THRESHOLD` (free memory at a heap's top is kept up to it), unless
`VEHPC_MALLOC=0` (or off, false, no), or the process set either through
glibc's own variables (`MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`),
or its C library is not glibc. A process then holds up to `TRIM_THRESHOLD` of
free memory per heap that it would otherwise have given back.
"""

import ctypes
import os

ENV = "VEHPC_MALLOC"
_OFF = ("0", "off", "false", "no")
_GLIBC_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
# glibc's `mallopt` parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# 32 MiB: glibc's largest mmap threshold on 64-bit systems.
MMAP_THRESHOLD = 32 << 20
TRIM_THRESHOLD = 64 << 20

tuned = False  # whether `keep_freed_memory` set the thresholds


def _glibc():
    """The process's C library if it is glibc, else `None`."""
    try:
        libc = ctypes.CDLL(None)
    except (OSError, TypeError):  # pragma: no cover - Windows, or static
        return None
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None
    return libc


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (see the module's docstring) unless
    `VEHPC_MALLOC` is off or the process set them; whether they were set."""
    global tuned
    if os.environ.get(ENV, "").strip().lower() in _OFF:
        return False
    if any(name in os.environ for name in _GLIBC_ENV):
        return False
    libc = _glibc()
    if libc is None:
        return False
    libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    ok &= libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    tuned = tuned or ok
    return ok
