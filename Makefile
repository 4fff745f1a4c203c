# PushCell: `make demo` runs the main job, `make test` the whole test suite; both set up first.
VENV ?= .venv
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)

.PHONY: setup test demo lint format colcon clean

setup:
	@scripts/setup.sh

test: setup
	@scripts/run_tests.sh

demo: setup
	@$(VENV)/bin/pushcell demo

lint: setup
	@$(VENV)/bin/ruff check src test scripts
	@$(VENV)/bin/ruff format --check src test scripts

format: setup
	@$(VENV)/bin/ruff format src test scripts
	@$(VENV)/bin/ruff check --fix src test scripts

# Build every package with colcon into ros2_ws/ (as on a full ROS install) and run colcon test.
colcon: setup
	@scripts/colcon_build.sh --test --event-handlers console_cohesion+

clean:
	rm -rf build ros2_ws/build ros2_ws/install ros2_ws/log
