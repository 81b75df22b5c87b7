"""Point the ROS wheels' exported CMake files at this venv's Python (idempotent).

The ros-jazzy-* wheels were built against /opt/python/cp311-cp311 and their exported
``share/*/cmake/*.cmake`` files hard-code its include dir and site-packages; configuring
msgs_spec/ fails with "includes non-existent path" until they name this interpreter's.
Usage: python scripts/fix_ros_cmake.py <venv>
"""

import sys
import sysconfig
from pathlib import Path

WHEEL_PREFIX = "/opt/python/cp311-cp311"


def main(venv: str) -> int:
    prefix = Path(venv).resolve()
    include = sysconfig.get_paths()["include"]
    site = sysconfig.get_paths()["purelib"]
    ver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    replacements = {
        f"{WHEEL_PREFIX}/include/{ver}": include,
        f"{WHEEL_PREFIX}/lib/{ver}/site-packages": site,
    }
    changed = 0
    for f in prefix.glob("share/*/cmake/*.cmake"):
        text = f.read_text()
        if WHEEL_PREFIX not in text:
            continue
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            f.write_text(new)
            changed += 1
    print(f"fix_ros_cmake: rewrote {changed} files under {prefix}/share (include={include}, site-packages={site})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else sys.prefix))
