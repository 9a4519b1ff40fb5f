"""The node graph of `avc run`, for a full ROS 2 install: ros2 launch avc_ros avc.launch.py

    ros2 launch avc_ros avc.launch.py mode:=lockstep duration:=20.0 bag:=bags/run1
    ros2 launch avc_ros avc.launch.py params_file:=/path/to/my.yaml record:=false

Mirrors avc_ros.graph: the same four nodes, one parameter file, use_sim_time in
lockstep, and the plant waiting for three subscribers (two without the recorder).
Unlike `avc run`, it does not analyse the bag afterwards: run `avc analyze BAG`.
"""

import os

from ament_index_python.packages import get_package_share_directory
from avc_ros import interfaces
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("avc_ros"), "config", "avc.yaml")
    params = LaunchConfiguration("params_file")
    mode = LaunchConfiguration("mode")
    record = LaunchConfiguration("record")
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    common = [params, {"timing_mode": mode}]
    sim_time = {"use_sim_time": lockstep}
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
            Node(
                package="avc_ros",
                executable="recorder_node",
                parameters=[{"output": LaunchConfiguration("bag"), "subscribe_last": interfaces.absolute(interfaces.STATE_TOPIC)}],
                condition=IfCondition(record),
            ),
            Node(package="avc_ros", executable="identifier_node", parameters=[*common, sim_time]),
            Node(package="avc_ros", executable="controller_node", parameters=[*common, sim_time]),
            Node(
                package="avc_ros",
                executable="plant_node",
                parameters=[
                    *common,
                    {
                        "duration": LaunchConfiguration("duration"),
                        "wait_for_subscribers": PythonExpression(["3 if '", record, "' == 'true' else 2"]),
                    },
                ],
            ),
        ]
    )
