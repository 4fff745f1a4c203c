from setuptools import find_packages, setup

package_name = "object_tracker"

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
    description="Model-based 6-DoF visual tracker of the pushed object.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["tracker_node = object_tracker.tracker_node:main"],
        "pushcell.commands": ["track = object_tracker.cli:register"],
        "pushcell.benchmarks": ["tracker = object_tracker.bench:main"],
    },
)
