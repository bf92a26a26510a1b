"""The touch-sensor door: what a benchmark or a loop needs of a sensor that touches pixels, what each declares it
can do beyond touching, and the registry sensors fill themselves (``@register_touch_sensor``; docs/ARCHITECTURE.md,
"Adding a touch sensor").

A sensor ``render``s a scene seed at the ensemble's resolution (the frame carries its scene), says which pixels of
that frame are ``allowed`` (valid depth, and whatever it can reach), and makes a ``toucher`` -- a fresh one per
(frame, strategy), so no strategy inherits another's state -- that maps pixels (n, 2) to (n, 3) rows
(u, v, depth_m), NaN where a touch failed.
"""
from __future__ import annotations

import re
from typing import Any, Callable, ClassVar

import numpy as np

from ..errors import ProbeMDEError
from ..planning.base import AllowedMask
from ..sim.scene import DEFAULT_SCENE_KIND, Frame, make_scene, render_frame
from ..validation import shown

#: toucher(pixels (n, 2) int (u, v)) -> (n, 3) float (u, v, depth_m) on the frame's grid; NaN row = failed
Toucher = Callable[[np.ndarray], np.ndarray]

__all__ = ["TouchSensor", "Toucher", "register_touch_sensor", "touch_sensor_names",
           "touch_sensor_class", "make_touch_sensor", "valid_depth"]


class TouchSensor:
    """Base of every touch sensor. A subclass declares, as class attributes, ``probe`` (its name: ``probemde
    benchmark --probe NAME``), ``name`` (what a benchmark's JSON calls its touches) and what its touchers can do:

    - ``sees_predictions``: ``toucher.see(depth_m, std_m)`` is called with each prediction before its targets
      (e.g. to check the arm's body against the predicted tissue);
    - ``simulates_time``: ``toucher.simulated_s`` is the probing time simulated so far (seconds);
    - ``reports_results``: ``toucher.results`` lists one record per probe with ``status``, ``safety_stop`` and
      ``max_body_penetration_m``.

    It is built with keyword options only: ``seed`` (the generator seed of its random streams), ``scene_kind``
    (the scene source it renders) and its own.
    """

    probe: ClassVar[str] = ""
    name: ClassVar[str] = ""
    sees_predictions: ClassVar[bool] = False
    simulates_time: ClassVar[bool] = False
    reports_results: ClassVar[bool] = False

    def __init__(self, *, seed: int = 0, scene_kind: str = DEFAULT_SCENE_KIND):
        self.seed = int(seed)
        self.scene_kind = scene_kind

    def render(self, seed: int, width: int, height: int) -> Frame:
        """Scene ``seed`` of the sensor's scene source at width x height; the frame carries its scene."""
        return render_frame(make_scene(int(seed), kind=self.scene_kind), int(width), int(height))

    def allowed(self, frame: Frame) -> AllowedMask:
        """Pixels a planner may choose on ``frame``: a mask, or one computed from each prediction."""
        return valid_depth(frame)

    def toucher(self, frame: Frame, strategy: str) -> Toucher:
        raise NotImplementedError


_SENSORS: dict[str, type[TouchSensor]] = {}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def register_touch_sensor(cls: type[TouchSensor]) -> type[TouchSensor]:
    """Class decorator: register a touch sensor under its ``probe`` name."""
    if not (isinstance(cls, type) and issubclass(cls, TouchSensor)):
        raise TypeError(f"{cls!r} is not a TouchSensor subclass")
    if not isinstance(cls.probe, str) or not _NAME.match(cls.probe):
        raise TypeError(f"touch sensor {cls.__name__} needs a lower-case 'probe' name, got {cls.probe!r}")
    known = _SENSORS.get(cls.probe)
    if known is not None and known.__qualname__ != cls.__qualname__:
        raise TypeError(f"touch sensor '{cls.probe}' is taken by {known.__module__}.{known.__qualname__}")
    _SENSORS[cls.probe] = cls
    return cls


def touch_sensor_names() -> tuple[str, ...]:
    return tuple(_SENSORS)


def touch_sensor_class(probe: str) -> type[TouchSensor]:
    try:
        return _SENSORS[probe]
    except (KeyError, TypeError):
        raise ProbeMDEError(f"unknown touch sensor {shown(probe)} (expected one of {', '.join(_SENSORS)})") from None


def make_touch_sensor(probe: str, **options: Any) -> TouchSensor:
    """The sensor registered as ``probe``, built with ``options`` (``seed``, ``scene_kind`` and its own)."""
    cls = touch_sensor_class(probe)
    try:
        return cls(**options)
    except TypeError as exc:
        raise ProbeMDEError(f"touch sensor '{probe}': {exc}") from None


def valid_depth(frame: Any) -> np.ndarray:
    """(H, W) pixels with finite positive ground-truth depth."""
    gt = np.asarray(frame.depth, dtype=np.float64)
    return np.isfinite(gt) & (gt > 0)
