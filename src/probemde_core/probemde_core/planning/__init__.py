"""Probe planners: the door every planner comes through (base.py: the public base and the registry), the paper's
planner and baselines, the coverage designs, look-ahead, the exhaustive grid and SVGD.

Importing the package registers the built-in planners, in report order; a plug-in planner is one module with a
``@register_planner`` class (docs/ARCHITECTURE.md, "Adding a planner").
"""
from . import random_selection, spaced_random, farthest_point, greedy_variance, stein_variance  # noqa: F401
from . import greedy_gradient, probemde, lookahead  # noqa: F401  (the rest of the built-ins, in report order)
from .base import (AllowedMask, Planner, arm_touch_options, make_planner, needs_ensemble, planner_class,
                   planner_colour, planner_label, planner_names, planner_options, register_planner,
                   uncertainty_free_names, uncertainty_guided_names, with_arm_touch_options)
from .pixels import free_pixels

__all__ = ["AllowedMask", "Planner", "arm_touch_options", "make_planner", "needs_ensemble", "planner_class",
           "planner_colour", "planner_label", "planner_names", "planner_options", "register_planner",
           "uncertainty_free_names", "uncertainty_guided_names", "with_arm_touch_options", "free_pixels"]
