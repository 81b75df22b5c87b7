"""navq_core.train.heap: glibc's mmap threshold fixed for training (checked in fresh processes)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from navq_core.train import heap

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")

# In a fresh process: free a 30 MB block (glibc then raises its dynamic mmap threshold above
# 4 MiB), then allocate 4 MiB and report whether that block lies outside the [heap] (its own mapping).
PROBE = textwrap.dedent("""
    import ctypes, sys
    from navq_core.train.heap import bound_heap_fragmentation
    libc = ctypes.CDLL(None)
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, (ctypes.c_size_t,)
    libc.free.argtypes = (ctypes.c_void_p,)
    set_here = bound_heap_fragmentation() if sys.argv[1] == "bound" else None
    libc.free(libc.malloc(30 << 20))
    block = libc.malloc(4 << 20)
    with open("/proc/self/maps") as f:
        heap = [[int(a, 16) for a in ln.split()[0].split("-")] for ln in f if ln.rstrip().endswith("[heap]")]
    print(set_here, not any(lo <= block < hi for lo, hi in heap))  # True: its own mapping, outside the brk heap
    libc.free(block)
""")


def _probe(mode: str, **env: str) -> str:
    import os

    run = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k not in ("MALLOC_MMAP_THRESHOLD_", "GLIBC_TUNABLES")} | env)
    return run.stdout.strip()


def test_a_fixed_threshold_gives_a_large_block_its_own_mapping() -> None:
    assert _probe("default") == "None False"  # glibc's dynamic threshold: from the heap
    assert _probe("bound") == "True True"


def test_the_users_own_setting_wins() -> None:
    assert _probe("bound", MALLOC_MMAP_THRESHOLD_=str(64 << 20)) == "False False"
    assert _probe("bound", GLIBC_TUNABLES=f"glibc.malloc.mmap_threshold={64 << 20}") == "False False"
    assert _probe("bound", GLIBC_TUNABLES="glibc.malloc.arena_max=2") == "True True"  # another tunable: ours still applies


def test_it_can_be_called_again() -> None:
    assert heap.bound_heap_fragmentation() == heap.bound_heap_fragmentation()
