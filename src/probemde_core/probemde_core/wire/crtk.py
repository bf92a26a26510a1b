"""The CRTK topics a CRTK arm driver and a CRTK device share (Collaborative Robotics Toolkit naming, as the
Virtuoso's ROS interface and the dVRK use), per arm under its namespace (e.g. /ves/right), with their ROS types.

crtk_msgs has no wheel here: the operating state is a std_msgs/String holding the CRTK state name (ENABLED,
DISABLED, PAUSED, FAULT) and hold is a std_msgs/Empty, where a full CRTK install has crtk_msgs/OperatingState and
a StringStamped command.
"""
from __future__ import annotations

POSE_TYPE = "geometry_msgs/msg/PoseStamped"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
FLOAT64_TYPE = "std_msgs/msg/Float64"
BOOL_TYPE = "std_msgs/msg/Bool"
STRING_TYPE = "std_msgs/msg/String"
EMPTY_TYPE = "std_msgs/msg/Empty"

#: topic suffix -> ROS type of a CRTK arm's topics
CRTK_TOPICS: dict[str, str] = {
    "measured_cp": POSE_TYPE, "setpoint_cp": POSE_TYPE, "servo_cp": POSE_TYPE, "move_cp": POSE_TYPE,
    "measured_js": JOINT_STATE_TYPE, "operating_state": STRING_TYPE, "hold": EMPTY_TYPE,
}
#: the four actuators of a Virtuoso arm as measured_js names them (after the arm's link prefix), in the order of the
#: arm model's actuator vector
ACTUATOR_NAMES = ("outer_rotation", "outer_translation", "inner_rotation", "inner_translation")
#: the contact signal of the simulated device: its capacitance reading [pF]
CAPACITANCE_SUFFIX = "capacitance"
#: CRTK operating states; a driver stops on FAULT
ENABLED, DISABLED, PAUSED, FAULT = "ENABLED", "DISABLED", "PAUSED", "FAULT"
OPERATING_STATES = (ENABLED, DISABLED, PAUSED, FAULT)


def default_namespace(arm_name: str) -> str:
    """A Virtuoso arm's CRTK namespace: /ves/<arm name> (the Virtuoso's /ves/left and /ves/right)."""
    return f"/ves/{arm_name}"


def crtk_topic(namespace: str, suffix: str) -> str:
    """The topic ``<namespace>/<suffix>`` (namespace '/ves/right' + 'measured_cp' -> '/ves/right/measured_cp')."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{suffix}"
