#!/usr/bin/env bash
# One-command set-up of the PushCell venv from package registries only (make setup).
# Idempotent: when nothing that set-up depends on has changed since the last successful run,
# it only checks the stamp and exits.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=${PUSHCELL_VENV:-$ROOT/.venv}
PYTHON=${PYTHON:-python3}
STAMP=$VENV/.pushcell-setup-stamp

# Everything that changes what set-up produces.
inputs_hash() {
  {
    cat requirements/requirements.txt requirements/constraints.txt scripts/setup.sh \
        scripts/fix_ros_wheel_cmake.py
    find src -path '*/push_interfaces/*' -type f \( -name '*.msg' -o -name '*.srv' -o -name '*.action' \
        -o -name CMakeLists.txt -o -name package.xml \) | sort | xargs cat
    find src -maxdepth 2 \( -name setup.py -o -name setup.cfg -o -name package.xml \) | sort | xargs cat
  } | sha256sum | cut -d' ' -f1
}

# One set-up at a time (several shells or helpers may call make setup at once).
mkdir -p "$ROOT/build"
exec 9>"$ROOT/build/.setup.lock"
flock 9

want=$(inputs_hash)
if [[ -f $STAMP && "$(cat "$STAMP")" == "$want" && -x $VENV/bin/python ]]; then
  echo "setup: up to date ($VENV)"
  exit 0
fi

start=$(date +%s)
if [[ ! -x $VENV/bin/python ]]; then
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)

echo "setup: installing pinned packages"
"${PIP[@]}" install -q wheel -c requirements/constraints.txt
"${PIP[@]}" install -q -r requirements/requirements.txt -c requirements/constraints.txt

echo "setup: fixing the ROS wheels' CMake include paths"
"$VENV/bin/python" scripts/fix_ros_wheel_cmake.py "$VENV"

echo "setup: building push_interfaces into the venv"
mkdir -p "$ROOT/build"
export AMENT_PREFIX_PATH=$VENV
export PATH=$VENV/bin:$PATH
BUILD=$ROOT/build/push_interfaces
cmake -S src/push_interfaces -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF \
  -DPython3_EXECUTABLE="$VENV/bin/python" > "$ROOT/build/push_interfaces.log" 2>&1 \
  && cmake --build "$BUILD" -j2 >> "$ROOT/build/push_interfaces.log" 2>&1 \
  && cmake --install "$BUILD" >> "$ROOT/build/push_interfaces.log" 2>&1 \
  || { echo "setup: push_interfaces build failed; see build/push_interfaces.log" >&2; tail -30 "$ROOT/build/push_interfaces.log" >&2; exit 1; }

echo "setup: installing the project packages (editable)"
pkgs=()
for setup_py in src/*/setup.py; do pkgs+=(-e "$(dirname "$setup_py")"); done
"${PIP[@]}" install -q --no-deps --no-build-isolation "${pkgs[@]}"
# Editable installs skip data_files: register each package in the venv's ament index as a
# ROS install would, so `pushcell run` and ament_index_python find them. setup.cfg puts the
# executables in <venv>/lib/<pkg>/, where ros2 run looks.
index=$VENV/share/ament_index/resource_index/packages
mkdir -p "$index"
for setup_py in src/*/setup.py; do
  pkg=$(basename "$(dirname "$setup_py")")
  touch "$index/$pkg"
  mkdir -p "$VENV/share/$pkg"
  cp "src/$pkg/package.xml" "$VENV/share/$pkg/package.xml"
  # Package data a node finds through the ament index (urdf/, config/, launch/ ...).
  for data_dir in urdf config launch models data; do
    [[ -d src/$pkg/$data_dir ]] && ln -sfn "$ROOT/src/$pkg/$data_dir" "$VENV/share/$pkg/$data_dir"
  done
done
ln -sf ../lib/pushcell_common/pushcell "$VENV/bin/pushcell"

"$VENV/bin/python" -c "import rclpy, pybullet, cv2, push_interfaces.msg, pushcell_common" \
  || { echo "setup: import check failed" >&2; exit 1; }
echo "$want" > "$STAMP"
echo "setup: done in $(( $(date +%s) - start )) s ($VENV)"
