#!/usr/bin/env bash
# Build (and with --test, test) every package under src/ with colcon in ros2_ws/, as on a full ROS
# install: `colcon build --base-paths src` from ros2_ws/ (ros2_ws/src links to ../src).
# After the build, scripts/check_colcon_install.py checks that every executable is where
# `ros2 run` looks for it.
# Usage: scripts/colcon_build.sh [--test] [--build-base DIR --install-base DIR ...extra colcon args]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${PUSHCELL_VENV:-$PWD/.venv}
export AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH=$VENV/bin:$PATH
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
run_tests=0
if [[ ${1:-} == --test ]]; then run_tests=1; shift; fi
install_base=install
args=("$@")
for ((i = 0; i < ${#args[@]} - 1; i++)); do
  if [[ ${args[i]} == --install-base ]]; then install_base=${args[i + 1]}; fi
done
cd ros2_ws
colcon build --base-paths src "$@" \
  --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VENV/bin/python"
"$VENV/bin/python" ../scripts/check_colcon_install.py "$install_base"
if [[ $run_tests == 1 ]]; then
  colcon test --base-paths src --return-code-on-test-failure "$@"
fi
