"""Repair the CMake files of the ROS 2 Jazzy PyPI wheels inside a venv.

The wheels' exported CMake files name the wheel builder's interpreter paths
(/opt/python/cp311-cp311/...), which do not exist here; CMake then stops with
"Imported target ... includes non-existent path". We rewrite those paths, inside
the venv's own files only, to this interpreter's include dir and numpy's.
Idempotent: a second run changes nothing. See shared notes ros2-jazzy-from-pypi.md.
"""

import pathlib
import sys
import sysconfig

import numpy

BUILDER_PY_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILDER_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main(venv: str) -> int:
    share = pathlib.Path(venv) / "share"
    replacements = {
        BUILDER_NUMPY_INCLUDE: numpy.get_include(),
        BUILDER_PY_INCLUDE: sysconfig.get_paths()["include"],
    }
    changed = 0
    for path in share.glob("*/cmake/**/*.cmake"):
        text = path.read_text()
        new = text
        for old, fixed in replacements.items():
            new = new.replace(old, fixed)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f"fix_wheel_cmake: rewrote {changed} CMake file(s) under {share}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else sys.prefix))
