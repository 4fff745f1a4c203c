#!/usr/bin/env python3
"""Check a colcon install tree as `ros2 run` needs it: every package under src/ installed, each
console script of an ament_python package under lib/<pkg>/, push_interfaces' messages installed.

    scripts/check_colcon_install.py INSTALL_BASE

Run by scripts/colcon_build.sh after every build (so by `make colcon` and CI); exits 1 naming
what is missing.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def console_scripts(setup_py: Path) -> list[str]:
    """Names of the console_scripts a package's setup.py declares."""
    tree = ast.parse(setup_py.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return [ast.literal_eval(e).split("=")[0].strip() for e in value.elts]
    return []


def missing_files(install: Path, source: Path = ROOT / "src") -> list[str]:
    """What a complete install of the packages under `source` would have and `install` lacks."""
    packages = sorted(p.parent.name for p in source.glob("*/package.xml"))
    if not packages:
        return [f"{source}/*/package.xml (no package to check)"]
    expected = [install / "push_interfaces/share/push_interfaces/msg/ObjectShape.msg"]
    for pkg in packages:
        expected.append(install / pkg / "share" / pkg / "package.xml")
        setup_py = source / pkg / "setup.py"
        if setup_py.is_file():
            expected += [install / pkg / "lib" / pkg / exe for exe in console_scripts(setup_py)]
    return [str(path) for path in expected if not path.is_file()]


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    missing = missing_files(Path(argv[0]).resolve())
    if missing:
        print("colcon install is incomplete, missing:\n  " + "\n  ".join(missing), file=sys.stderr)
        return 1
    print(f"colcon install complete: {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
