"""ProbeMDE ROS 2 shell: thin rclpy nodes over probemde_core, the session launcher and the CLI."""

__version__ = "0.1.0"
