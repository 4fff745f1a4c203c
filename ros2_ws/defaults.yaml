# colcon defaults for this workspace (COLCON_DEFAULTS_FILE=ros2_ws/defaults.yaml).
build:
  base-paths: ["src"]
  cmake-args: ["-DBUILD_TESTING=ON"]
test:
  base-paths: ["src"]
  return-code-on-test-failure: true
