from setuptools import find_packages, setup

package_name = "push_planner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="PushCell developers",
    description="Golem-style kinematics, IK, path planning and push trajectories for the Katana.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["planner_node = push_planner.planner_node:main"],
        "pushcell.commands": [],
        "pushcell.benchmarks": [
            "ik = push_planner.bench:ik_main",
            "planner = push_planner.bench:planner_main",
        ],
    },
)
