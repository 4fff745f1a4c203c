"""Rewrite the build machine's Python include paths baked into the ROS wheels' CMake files.

The ros-jazzy-* wheels export CMake config files that hard-code
/opt/python/cp311-cp311/include/python3.11 and that interpreter's numpy include directory
(see toolchain.md). Point them at this interpreter's paths so rosidl builds work.
Idempotent: files already rewritten are left alone.
"""

import pathlib
import re
import sys
import sysconfig

import numpy


def main(prefix: str) -> int:
    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    numpy_pattern = re.compile(r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/\S*?include")
    python_pattern = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
    changed = 0
    for path in pathlib.Path(prefix, "share").rglob("*.cmake"):
        text = path.read_text(errors="surrogateescape")
        if "/opt/python/" not in text:
            continue
        new = numpy_pattern.sub(numpy_include, text)
        new = python_pattern.sub(python_include, new)
        if new != text:
            path.write_text(new, errors="surrogateescape")
            changed += 1
    print(f"fix_ros_wheel_cmake: rewrote {changed} CMake file(s) under {prefix}/share")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else sys.prefix))
