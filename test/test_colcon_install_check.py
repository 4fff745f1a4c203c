"""scripts/check_colcon_install.py, the check `make colcon` runs after the colcon build (the build
itself runs in `make colcon`, not here: CI runs both, and building twice cost the suite 1.5 min)."""

import runpy
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECK = ROOT / "scripts/check_colcon_install.py"


def run_check(install: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CHECK), str(install)], capture_output=True, text=True, timeout=60)


def complete_install(install: Path) -> None:
    """The files a colcon install of src/ holds that the check looks at."""
    for path in runpy.run_path(str(CHECK))["missing_files"](install):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text("")


def test_an_empty_install_is_refused_naming_every_executable(tmp_path):
    result = run_check(tmp_path)
    assert result.returncode == 1
    for exe in [
        "katana_driver/lib/katana_driver/katana_driver_node",
        "sim_bridge/lib/sim_bridge/sim_node",
        "poe_predictor/lib/poe_predictor/predictor_node",
        "push_planner/lib/push_planner/planner_node",
        "object_tracker/lib/object_tracker/tracker_node",
        "pushcell_common/lib/pushcell_common/pushcell",
    ]:
        assert str(tmp_path / exe) in result.stderr, exe
    assert "push_interfaces/msg/ObjectShape.msg" in result.stderr
    assert result.stderr.count("package.xml") == 8  # every package, push_interfaces among them
    assert str(tmp_path / "push_interfaces/share/push_interfaces/package.xml") in result.stderr


def test_a_complete_install_passes_and_one_missing_executable_fails(tmp_path):
    complete_install(tmp_path)
    assert run_check(tmp_path).returncode == 0
    (tmp_path / "push_planner/lib/push_planner/planner_node").unlink()
    result = run_check(tmp_path)
    assert result.returncode == 1 and result.stderr.count(str(tmp_path)) == 1
    assert "planner_node" in result.stderr
