"""ROS 2 launch file of the ProbeMDE graph, for users with a full ROS install (`ros2 launch`).

    ros2 launch probemde_nodes probemde_session.launch.py seed:=200001 strategy:=random

Without ros2launch (as on PyPI-only machines) `probemde session` starts the same graph.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from probemde_core.config import config_dir

#: (executable, extra parameters from launch arguments)
NODES = [
    ("session_recorder", {"bag": LaunchConfiguration("bag")}),
    ("scene_publisher", {"seed": LaunchConfiguration("seed")}),
    ("mde_server", {"weights": LaunchConfiguration("weights")}),
    ("probe_planner", {"strategy": LaunchConfiguration("strategy")}),
    ("arm_driver", {}),
]


def generate_launch_description() -> LaunchDescription:
    args = [
        DeclareLaunchArgument("seed", default_value="200000", description="scene seed"),
        DeclareLaunchArgument("strategy", default_value="probemde", description="point-selection strategy"),
        DeclareLaunchArgument("weights", default_value="", description="ensemble weights ('' = shipped default)"),
        DeclareLaunchArgument("bag", default_value="probemde_session_bag", description="bag directory to write"),
    ]
    nodes = [Node(package="probemde_nodes", executable=exe, name=exe, output="screen",
                  parameters=[str(config_dir() / f"{exe}.yaml"), extra]) for exe, extra in NODES]
    return LaunchDescription(args + nodes)
