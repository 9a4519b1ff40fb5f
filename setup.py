"""ament_python package: builds with colcon in a ROS 2 install, or pip-installs on its own."""

from glob import glob

from setuptools import find_packages, setup

package_name = "avc_ros"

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
            "avc = avc_ros.cli:main",
            "plant_node = avc_ros.nodes.plant_node:main",
            "identifier_node = avc_ros.nodes.identifier_node:main",
            "controller_node = avc_ros.nodes.controller_node:main",
            "recorder_node = avc_ros.nodes.recorder_node:main",
            "replay_node = avc_ros.nodes.replay_node:main",
            "loop_container = avc_ros.nodes.container:main",
            "live_node = avc_ros.nodes.live_node:main",
        ],
        # plant drivers; third-party packages add theirs to the same group
        "avc_ros.drivers": [
            "sim = avc_ros.drivers.sim:SimDriver",
            "udp = avc_ros.drivers.udp:UdpDriver",
        ],
        # disturbance estimators hosted by identifier_node (parameter ``method``); third parties add theirs
        "avc_ros.estimators": [
            "algebraic = avc_ros.core.harmonic:AlgebraicEstimator",
            "algebraic_tracking = avc_ros.core.tracking:AlgebraicTrackingEstimator",
            "algebraic_ekf = avc_ros.core.refine:ModelTrackingEstimator",
            "anf = avc_ros.core.peers.anf:AdaptiveNotchEstimator",
            "rls_ar = avc_ros.core.peers.rls_ar:RlsArEstimator",
            "sdft = avc_ros.core.peers.sdft:SlidingDftEstimator",
            "ekf = avc_ros.core.peers.ekf:ExtendedKalmanEstimator",
        ],
    },
)
