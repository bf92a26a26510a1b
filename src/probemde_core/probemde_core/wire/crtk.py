"""The CRTK names a CRTK arm driver and a CRTK device share (Collaborative Robotics Toolkit naming, as the
Virtuoso's ROS interface and the dVRK use): each arm's topics under its namespace (e.g. /ves/right), its actuators'
names, its operating states. The topics and their types are listed in docs/HARDWARE.md.

crtk_msgs has no wheel here: the operating state is a std_msgs/String holding the CRTK state name (ENABLED,
DISABLED, PAUSED, FAULT) and hold is a std_msgs/Empty, where a full CRTK install has crtk_msgs/OperatingState and
a StringStamped command.
"""
from __future__ import annotations

#: the four actuators of a Virtuoso arm as measured_js names them (after the arm's link prefix), in the order of the
#: arm model's actuator vector
ACTUATOR_NAMES = ("outer_rotation", "outer_translation", "inner_rotation", "inner_translation")
#: the contact signal of the simulated device: its capacitance reading [pF]
CAPACITANCE_SUFFIX = "capacitance"
#: the CRTK operating states the simulated device reports (CRTK also has DISABLED and PAUSED); a driver stops on FAULT
ENABLED, FAULT = "ENABLED", "FAULT"


def default_namespace(arm_name: str) -> str:
    """A Virtuoso arm's CRTK namespace: /ves/<arm name> (the Virtuoso's /ves/left and /ves/right)."""
    return f"/ves/{arm_name}"


def crtk_topic(namespace: str, suffix: str) -> str:
    """The topic ``<namespace>/<suffix>`` (namespace '/ves/right' + 'measured_cp' -> '/ves/right/measured_cp')."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{suffix}"
