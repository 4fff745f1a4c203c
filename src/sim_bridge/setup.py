from glob import glob

from setuptools import find_packages, setup

package_name = "sim_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/urdf", glob("urdf/*")),
        ("share/" + package_name + "/config", glob("config/*")),
        ("share/" + package_name + "/launch", glob("launch/*")),
    ],
    install_requires=["setuptools"],
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="PushCell developers",
    description="pybullet stand-in for the Katana cell: arm, table, objects, camera and firmware emulator.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["sim_node = sim_bridge.sim_node:main"],
        "pushcell.commands": ["sim = sim_bridge.cli:register"],
        "pushcell.benchmarks": ["sim = sim_bridge.bench:main"],
    },
)
