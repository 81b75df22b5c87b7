"""Refuse to start `make setup` on a disk that cannot hold the venv (one line naming the place and the sizes).

A fresh venv of the pinned requirements (torch, open_clip, the ROS wheels) takes about 7 GiB; when the
disk fills part-way, pip leaves a half-installed venv and the error surfaces later and elsewhere (cmake
not finding std_msgs while building navq_msgs). Checked before pip runs; a venv that already holds torch
only tops up, so it needs far less.
Usage: python scripts/check_disk.py <venv>
"""

import shutil
import sys
from pathlib import Path

FRESH_VENV_GIB = 8.0  # measured: a fresh `make setup` venv is 7.1 GiB, plus pip's unpack space
TOP_UP_GIB = 1.5  # re-pinning a few packages in a venv that has torch: the largest wheels we pin, unpacked
GIB = 2**30


def needed_gib(venv: Path) -> float:
    has_torch = any(venv.glob("lib/python3*/site-packages/torch/__init__.py"))
    return TOP_UP_GIB if has_torch else FRESH_VENV_GIB


def main(venv: str) -> int:
    path = Path(venv).resolve()
    free = shutil.disk_usage(path if path.exists() else path.parent).free / GIB
    need = needed_gib(path)
    if free < need:
        print(f"make setup: {free:.1f} GiB free on the disk of {path}; installing navq's pinned packages needs "
              f"about {need:.0f} GiB: free some space (old clones' .venv, ~/.cache/pip) and run make again",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else ".venv"))
