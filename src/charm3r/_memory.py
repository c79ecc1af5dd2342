"""The C allocator's handling of freed memory, set once for a ``charm3r`` process.

On CPU, PyTorch takes every tensor's memory from ``malloc``. glibc serves a block above its mmap
threshold (which it raises as it goes, to at most 32 MiB) with a mapping of its own, and unmaps it
when the tensor dies; a training step makes and drops activations far larger than that, so every
step faults their pages in again and the kernel zeroes them: 490,000 to 600,000 page faults and 13%
to 16% of the CPU time a step for DEVIANT's SES backbone at batch 8 (``benchmarks/allocator.py``;
the README's Benchmarks). :func:`keep_freed_memory` asks glibc to serve every block from its heap
(``M_MMAP_MAX`` 0) and not to hand the heap's free top back (``M_TRIM_THRESHOLD`` at its largest,
2 GiB), so freed memory is reused: the same arithmetic on the same bytes (the benchmark checks the
trained weights' hash), without the faults, for about 0.5 GB more resident memory.

The heap can still grow where glibc 2.36 cannot reuse a freed block: an aligned request (PyTorch's
``posix_memalign``) asks for a little more than the block it freed, so a program that makes one
large size again and again between small allocations extends the heap each time. A training loop's
blocks of many sizes merge as they are freed; set ``CHARM3R_MALLOC=default`` if memory grows.

Set by the command line (``charm3r.cli.main``) before any work; data-loader workers forked from it
inherit it. ``CHARM3R_MALLOC=default`` in the environment leaves glibc's own settings, as does any
other C library (the function then does nothing).
"""

from __future__ import annotations

import ctypes
import os
import sys

from .errors import ConfigError

M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc's malloc.h
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int
ENV = "CHARM3R_MALLOC"


def keep_freed_memory() -> bool:
    """Keep freed memory in glibc's heap for reuse; True when set, False where left as it was
    (``CHARM3R_MALLOC=default``, not Linux, or a C library other than glibc)."""
    choice = os.environ.get(ENV, "keep")
    if choice not in ("keep", "default"):
        raise ConfigError(f"environment variable {ENV}={choice!r}: expected 'keep' or 'default'")
    if choice == "default" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # glibc's alone: musl's mallopt does nothing
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return mallopt(M_MMAP_MAX, 0) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
