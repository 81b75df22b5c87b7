"""glibc's heap in a training process: large tensors from their own mappings, not the heap.

glibc serves an allocation below its *mmap threshold* from the heap and, each time a larger
mmapped block is freed, raises that threshold to the block's size (up to 32 MiB on 64-bit).
A training step allocates and frees thousands of 1-30 MB activation tensors whose shapes
change with every batch's padding; once the threshold has risen they all come from the heap,
which fragments: its free holes are too small or misplaced for the next batch, and the
resident size creeps up with the iterations. Fixing the threshold at 1 MiB gives each such
tensor its own mapping, handed back to the kernel when it is freed.

Measured (REVERIE history-only agent, offline batches of 128 states, bf16, one thread):
peak RSS 4.7 GB over 150 iterations with the threshold fixed vs ~7 GB by iteration 150 with
glibc's default, and no measurable cost per step (alternating the two in one process every
30 steps: 2.60 / 2.97 s vs 2.53 / 2.71 / 3.09 s).

    bound_heap_fragmentation()   # once, before training; Trainer.run() calls it

A user's own ``MALLOC_MMAP_THRESHOLD_`` or ``glibc.malloc.mmap_threshold`` tunable wins; on a
libc without ``mallopt`` (musl, macOS) nothing changes.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

log = logging.getLogger(__name__)

MMAP_THRESHOLD_BYTES = 1 << 20  # 1 MiB: above the per-token buffers, below the per-batch activations (1-30 MB)
M_MMAP_THRESHOLD = -3  # <malloc.h>: mallopt's parameter number for the mmap threshold


def _user_set_threshold() -> bool:
    return "MALLOC_MMAP_THRESHOLD_" in os.environ or "glibc.malloc.mmap_threshold" in os.environ.get("GLIBC_TUNABLES", "")


def bound_heap_fragmentation(threshold: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold at ``threshold`` bytes; True when it was set here."""
    if not sys.platform.startswith("linux") or _user_set_threshold():
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process already runs on
    except (OSError, AttributeError):
        return False  # not glibc
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, threshold) == 1
    if ok:
        log.debug("glibc mmap threshold fixed at %d bytes", threshold)
    return ok


__all__ = ["MMAP_THRESHOLD_BYTES", "bound_heap_fragmentation"]
