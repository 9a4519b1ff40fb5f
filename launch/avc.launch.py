"""The node graph of `avc run`, for a full ROS 2 install: ros2 launch avc_ros avc.launch.py

    ros2 launch avc_ros avc.launch.py mode:=lockstep duration:=20.0 bag:=bags/run1
    ros2 launch avc_ros avc.launch.py params_file:=/path/to/my.yaml record:=false
    ros2 launch avc_ros avc.launch.py mode:=realtime layout:=processes   # one process per node

The nodes, their names, parameter files and overrides come from avc_ros.app.graph_plan.graph_nodes, the
definition `avc run` uses too (test/test_launch.py checks that they agree). Each Node has name=, so
launch_ros writes its overrides under the node's name, where they beat the shared file's node section; the
loop_container of the composed layout (the default, as in `avc run`) gets its hosted nodes' overrides as a
parameter file of /**/NODE sections, written when the launch file runs and removed when the launch process
exits (the nodes have read it by then).
Unlike `avc run`, it does not analyse the bag afterwards: run `avc analyze BAG`.
"""

import atexit
import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def _remove(path):
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def nodes(context):
    """The Node actions, from the launch arguments' values (plain strings)."""
    from avc_ros.app.graph_plan import graph_nodes

    names = ("params_file", "mode", "duration", "record", "bag", "layout")
    arg = {k: LaunchConfiguration(k).perform(context) for k in names}
    specs = graph_nodes(
        arg["params_file"],
        arg["bag"],
        lockstep=arg["mode"] == "lockstep",
        record=arg["record"].lower() == "true",
        duration=float(arg["duration"]),
        layout=arg["layout"],
    )
    common = {"timing_mode": arg["mode"]}

    def parameters(spec):
        if not spec.hosted:
            return [*spec.params_files, {**(common if spec.name != "recorder_node" else {}), **spec.overrides}]
        # a container: each hosted node's overrides under its own name, in a file
        with tempfile.NamedTemporaryFile("w", prefix="avc_launch_", suffix=".yaml", delete=False) as f:
            f.write(spec.overrides_yaml({h.name: common for h in spec.hosted}))
        atexit.register(_remove, f.name)
        return [*spec.params_files, f.name]

    return [
        Node(
            package="avc_ros", executable=spec.executable, name=spec.name, parameters=parameters(spec), output="screen"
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
            DeclareLaunchArgument("layout", default_value="composed", choices=["composed", "processes"]),
            OpaqueFunction(function=nodes),
        ]
    )
