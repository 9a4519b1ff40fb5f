"""The node graph of `avc run`, for a full ROS 2 install: ros2 launch avc_ros avc.launch.py

    ros2 launch avc_ros avc.launch.py mode:=lockstep duration:=20.0 bag:=bags/run1
    ros2 launch avc_ros avc.launch.py params_file:=/path/to/my.yaml record:=false

The nodes, their names, parameter files and overrides come from avc_ros.graph_plan.graph_nodes, the
definition `avc run` uses too (test/test_launch.py checks that they agree). Each Node has name=, so
launch_ros writes its overrides under the node's name, where they beat the shared file's node section.
Unlike `avc run`, it does not analyse the bag afterwards: run `avc analyze BAG`.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def nodes(context):
    """The Node actions, from the launch arguments' values (plain strings)."""
    from avc_ros.graph_plan import graph_nodes

    arg = {k: LaunchConfiguration(k).perform(context) for k in ("params_file", "mode", "duration", "record", "bag")}
    specs = graph_nodes(
        arg["params_file"],
        arg["bag"],
        lockstep=arg["mode"] == "lockstep",
        record=arg["record"].lower() == "true",
        duration=float(arg["duration"]),
    )
    common = {"timing_mode": arg["mode"]}
    return [
        Node(
            package="avc_ros",
            executable=spec.executable,
            name=spec.name,
            parameters=[*spec.params_files, {**(common if spec.name != "recorder_node" else {}), **spec.overrides}],
            output="screen",
        )
        for spec in specs
    ]


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("avc_ros"), "config", "avc.yaml")
    return LaunchDescription(
        [
            # DDS discovery stays on this machine unless the user chose otherwise
            SetEnvironmentVariable(
                "ROS_AUTOMATIC_DISCOVERY_RANGE", os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            ),
            DeclareLaunchArgument("params_file", default_value=default_params),
            DeclareLaunchArgument("mode", default_value="lockstep", choices=["lockstep", "realtime"]),
            DeclareLaunchArgument("duration", default_value="20.0", description="s of sample time; 0 = unbounded"),
            DeclareLaunchArgument("record", default_value="true"),
            DeclareLaunchArgument("bag", default_value="bags/avc-launch"),
            OpaqueFunction(function=nodes),
        ]
    )
