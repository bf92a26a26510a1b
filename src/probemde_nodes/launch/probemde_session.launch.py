"""ROS 2 launch file of the ProbeMDE graph, for users with a full ROS install (`ros2 launch`).

    ros2 launch probemde_nodes probemde_session.launch.py seed:=200001 strategy:=random

It starts the graph of `probemde session` (as --isolate: every node its own process), each node with the
session's parameters and defaults (session_runner.launch_params), so the two cannot drift; the launch arguments
below set the parameters they name. Without ros2launch (as on PyPI-only machines) `probemde session` starts it.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

#: launch argument -> (description, the (node, parameter) it sets; its default is the first one's)
ARGUMENTS = {
    "seed": ("scene seed (a held-out scene)", [("scene_publisher", "seed"), ("probe_planner", "scene_seed"),
                                                ("arm_driver", "scene_seed")]),
    "strategy": ("point-selection strategy", [("probe_planner", "strategy"), ("arm_driver", "stream")]),
    "weights": ("ensemble weights directory or shipped name", [("mde_server", "weights"),
                                                               ("probe_planner", "weights")]),
    "bag": ("bag directory to write", [("session_recorder", "bag")]),
}
#: the bag's default (`probemde session` writes OUT/bag)
BAG = "probemde_session_bag"


def generate_launch_description() -> LaunchDescription:
    from probemde_core.config import config_dir
    from probemde_nodes.session_runner import launch_params     # the graph's own defaults (imports rclpy)

    params = launch_params()
    params["session_recorder"]["bag"] = BAG
    args = []
    for name, (description, targets) in ARGUMENTS.items():
        node, key = targets[0]
        args.append(DeclareLaunchArgument(name, default_value=str(params[node][key]), description=description))
        for node, key in targets:
            if key in params[node]:
                params[node][key] = LaunchConfiguration(name)
    nodes = [Node(package="probemde_nodes", executable=exe, name=exe, output="screen",
                  parameters=[*[str(f) for f in [config_dir() / f"{exe}.yaml"] if f.is_file()], extra])
             for exe, extra in params.items()]
    return LaunchDescription(args + nodes)
