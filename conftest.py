"""Test-wide set-up: DDS on loopback and a ROS domain id of this run's own (toolchain.md)."""

import os

import pytest

from pushcell_common.ros_env import claim_domain_id, isolated_ros_environment

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(claim_domain_id())
os.environ.setdefault("AMENT_PREFIX_PATH", os.environ.get("VIRTUAL_ENV", ""))


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for subprocess nodes of one test: loopback discovery, a fresh domain id."""
    return isolated_ros_environment()
