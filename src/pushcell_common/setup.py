from setuptools import find_packages, setup

package_name = "pushcell_common"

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
    description="Shared ROS-free rigid-body math, object shapes, trial bags and the pushcell CLI.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["pushcell = pushcell_common.cli:main"],
    },
)
