from setuptools import find_packages, setup

package_name = "poe_predictor"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"poe_predictor.experiments": ["*.csv"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="PushCell developers",
    description="Product-of-experts push prediction, baselines and simplified physics.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["predictor_node = poe_predictor.predictor_node:main"],
        "pushcell.commands": [
            "experiment = poe_predictor.experiments.cli:register",
            "train = poe_predictor.cli:register_train",
            "predict = poe_predictor.cli:register_predict",
            "evaluate = poe_predictor.cli:register_evaluate",
        ],
        "pushcell.benchmarks": ["predictor = poe_predictor.bench:main"],
    },
)
