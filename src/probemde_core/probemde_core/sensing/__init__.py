"""Touch sensors a probing loop touches through: the door (touch_sensor.py: the base and the registry), ground-truth
depth and the simulated arms.

Importing the package registers the built-in sensors; a plug-in sensor is one module with a
``@register_touch_sensor`` class (docs/ARCHITECTURE.md, "Adding a touch sensor").
"""
from . import ground_truth, arm_sensor  # noqa: F401  (registers 'gt' and 'arm')
from .touch_sensor import (Toucher, TouchSensor, make_touch_sensor, register_touch_sensor, touch_sensor_class,
                           touch_sensor_names, valid_depth)

__all__ = ["Toucher", "TouchSensor", "make_touch_sensor", "register_touch_sensor", "touch_sensor_class",
           "touch_sensor_names", "valid_depth"]
