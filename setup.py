"""ament_python package: builds with colcon in a ROS 2 install, or pip-installs on its own."""

from glob import glob
from pathlib import Path
from runpy import run_path

from setuptools import find_packages, setup

package_name = "avc_ros"
# the built-in drivers, estimators and control laws: one table, read without importing the package
BUILTINS = run_path(str(Path(__file__).resolve().parent / "avc_ros" / "core" / "plugins.py"))["BUILTINS"]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=[
        "setuptools", "numpy", "numba", "scipy", "PyYAML", "matplotlib", "rich", "mcap", "rosbags", "zstandard", "lz4",
        "foxglove-sdk",
    ],
    # avc sweep --scheduler ADDRESS: the cases on a Dask distributed cluster
    extras_require={"dask": ["dask[distributed]"]},
    zip_safe=True,
    maintainer="avc_ros maintainers",
    maintainer_email="maintainers@avc-ros.org",
    description="Active vibration control with on-line algebraic identification (ROS 2 Jazzy).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "avc = avc_ros.app.cli:main",
            "plant_node = avc_ros.nodes.plant_node:main",
            "identifier_node = avc_ros.nodes.identifier_node:main",
            "controller_node = avc_ros.nodes.controller_node:main",
            "recorder_node = avc_ros.nodes.recorder_node:main",
            "replay_node = avc_ros.nodes.replay_node:main",
            "loop_container = avc_ros.nodes.container:main",
            "live_node = avc_ros.nodes.live_node:main",
        ],
        # plant drivers (avc_ros.drivers), disturbance estimators (avc_ros.estimators, identifier_node's
        # ``method``) and control laws (avc_ros.control_laws, controller_node's ``scheme``): third-party
        # packages add theirs to the same groups
        **{group: [f"{name} = {target}" for name, target in table.items()] for group, table in BUILTINS.items()},
    },
)
