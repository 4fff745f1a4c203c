from glob import glob

from setuptools import find_packages, setup

package_name = "pushcell_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.yaml")),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="PushCell developers",
    description="Bring-up of the whole PushCell cell: launch files, parameters and the main job (pushcell demo).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [],
        "pushcell.commands": [
            "demo = pushcell_bringup.demo:register",
            "record = pushcell_bringup.recording:register_record",
            "replay = pushcell_bringup.recording:register_replay",
            "health = pushcell_bringup.health:register",
        ],
        "pushcell.benchmarks": [],
    },
)
