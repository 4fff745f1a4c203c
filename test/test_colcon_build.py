"""colcon builds every package as on a full ROS install, executables under lib/<pkg>/."""

import ast
import subprocess
from pathlib import Path

import pytest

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


@pytest.mark.slow
def test_colcon_build_installs_every_executable(tmp_path):
    result = subprocess.run(
        [
            str(ROOT / "scripts/colcon_build.sh"),
            "--build-base",
            str(tmp_path / "build"),
            "--install-base",
            str(tmp_path / "install"),
            "--event-handlers",
            "console_direct-",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    packages = sorted(p.parent.name for p in (ROOT / "src").glob("*/package.xml"))
    assert "push_interfaces" in packages and len(packages) == 8
    for pkg in packages:
        assert (tmp_path / "install" / pkg / "share" / pkg / "package.xml").is_file(), pkg
        setup_py = ROOT / "src" / pkg / "setup.py"
        if setup_py.is_file():
            for exe in console_scripts(setup_py):
                assert (tmp_path / "install" / pkg / "lib" / pkg / exe).is_file(), f"{pkg}: {exe}"
    assert (tmp_path / "install/push_interfaces/share/push_interfaces/msg/ObjectShape.msg").is_file()
