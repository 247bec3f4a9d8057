"""Point the ROS message wheels' CMake exports at this venv's include dirs.

Each message wheel ships ``share/<pkg>/cmake/export_<pkg>__rosidl_generator_pyExport.cmake``
with the wheel builder's ``/opt/python/cp311-cp311/include/python3.11`` and its
numpy include directory hard-coded; building an interface package against the
wheels then fails. This rewrites those two strings to the running
interpreter's ``sysconfig`` include directory and ``numpy.get_include()``.

Idempotent: a file that no longer names the builder's paths is left alone.
Usage: python scripts/fixup_cmake_exports.py <venv prefix>
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

BUILDER_PY_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILDER_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def fixup(prefix: Path) -> int:
    import numpy

    replacements = {
        BUILDER_NUMPY_INCLUDE: numpy.get_include(),
        BUILDER_PY_INCLUDE: sysconfig.get_paths()["include"],
    }
    changed = 0
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        if "/opt/python/cp311-cp311" not in text:
            continue
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            tmp = path.with_suffix(path.suffix + ".tmp")
            tmp.write_text(new)
            tmp.replace(path)
            changed += 1
    return changed


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    changed = fixup(Path(argv[1]))
    if changed:
        print(f"setup: fixed include paths in {changed} CMake export file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
