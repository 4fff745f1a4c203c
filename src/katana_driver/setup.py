from setuptools import find_packages, setup

package_name = "katana_driver"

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
    description="Katana 6M180 driver: cubic trajectory segments streamed to the firmware over a serial link.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["katana_driver_node = katana_driver.driver_node:main"],
        "pushcell.commands": [],
        "pushcell.benchmarks": ["driver = katana_driver.bench:main"],
    },
)
