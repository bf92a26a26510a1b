"""The planner door: the public base every planner subclasses, what each declares about itself, and the registry
the planners fill themselves (``@register_planner`` on the class; docs/ARCHITECTURE.md, "Adding a planner").

Every planner has one method, ``select(prediction, measured_mask, n, generator, mask=None)``, which returns an
(n, 2) int64 array of pixels (u, v) = (column, row). The rules hold for all:

* a pixel is *free* when it lies in the image, is not in ``measured_mask`` (already touched), and is True in the
  optional ``mask`` of allowed pixels (e.g. valid depth or reachable by the arm). ``mask`` can be given to the
  constructor (applies to every call) and/or to ``select`` (that call); when both are given a pixel must be
  allowed by both;
* only free pixels are returned, never a duplicate; asking for more points than there are free pixels raises
  ProbeMDEError;
* the result depends only on the inputs and the numpy ``generator`` (same seed -> same pixels).
"""
from __future__ import annotations

import inspect
import re
from typing import Any, Callable, ClassVar, Iterable, Union

import numpy as np

from ..errors import ProbeMDEError
from ..model.prediction import Prediction
from ..validation import INT64_MAX, is_int, is_number, shown
from .pixels import free_pixels

#: allowed pixels: a fixed (H, W) mask, one computed from each prediction, or None (every pixel)
AllowedMask = Union[np.ndarray, Callable[[Prediction], Union[np.ndarray, None]], None]

__all__ = ["AllowedMask", "Planner", "register_planner", "planner_names", "planner_class", "planner_options",
           "make_planner", "needs_ensemble", "arm_touch_options", "with_arm_touch_options", "uncertainty_free_names",
           "uncertainty_guided_names", "planner_label", "planner_colour"]


class Planner:
    """A probe-point planner. A subclass declares, as class attributes:

    ``name`` (the strategy's name everywhere: the planner node's ``strategy``, benchmark rows, the CLI), ``label``
    (its name in reports), ``colour`` (``#rrggbb`` in figures; None: one fixed by the name), ``uncertainty_free``
    (it looks at no uncertainty: the coverage designs every guided planner is compared with), ``predicts_itself``
    (it predicts with an ensemble of its own: ``bind`` one before it selects) and ``arm_touch_options`` (options
    it takes for touches the arms measure, under the caller's own), and implements ``_select``. Its options are
    the keyword arguments of its ``__init__`` after ``mask``.
    """

    name: ClassVar[str] = ""
    label: ClassVar[str] = ""
    colour: ClassVar[str | None] = None
    uncertainty_free: ClassVar[bool] = False
    predicts_itself: ClassVar[bool] = False
    arm_touch_options: ClassVar[dict[str, Any]] = {}

    def __init__(self, mask: np.ndarray | None = None):
        self.mask = None if mask is None else np.asarray(mask, dtype=bool)

    def bind(self, ensemble: Any) -> None:
        """Give a planner that predicts by itself the ensemble to predict with (others need none)."""
        if self.predicts_itself:
            raise NotImplementedError(f"{type(self).__name__} predicts by itself and must implement bind")

    def select(self, prediction: Prediction, measured_mask: np.ndarray | None, n: int,
               generator: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """The next ``n`` probe pixels (n, 2) int64 (u, v), all free and distinct."""
        shape = tuple(np.shape(prediction.depth))
        if len(shape) != 2:
            raise ProbeMDEError(f"prediction depth must be (H, W), got shape {shape}")
        n = int(n)
        if n < 0:
            raise ProbeMDEError(f"number of probe points must be >= 0, got {n}")
        free = free_pixels(shape, measured_mask, self.mask, mask)
        n_free = int(free.sum())
        if n > n_free:
            raise ProbeMDEError(f"{self.name}: asked for {n} probe points but only {n_free} pixels are free "
                                "(not yet measured and allowed by the mask)")
        if n == 0:
            return np.zeros((0, 2), dtype=np.int64)
        measured = np.zeros(shape, dtype=bool) if measured_mask is None else np.asarray(measured_mask, dtype=bool)
        pixels = np.asarray(self._select(prediction, free, n, generator, measured), dtype=np.int64).reshape(-1, 2)
        if len(pixels) != n or not free[pixels[:, 1], pixels[:, 0]].all() or \
                len(np.unique(pixels, axis=0)) != n:
            raise ProbeMDEError(f"planner '{self.name}' broke the rules: it must return {n} distinct free pixels")
        return pixels

    def _select(self, prediction: Prediction, free: np.ndarray, n: int, generator: np.random.Generator,
                measured: np.ndarray) -> np.ndarray:
        raise NotImplementedError


#: name -> planner class, in registration order (the built-ins in report order, then plug-ins)
_PLANNERS: dict[str, type[Planner]] = {}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def register_planner(cls: type[Planner]) -> type[Planner]:
    """Class decorator: register a planner under its ``name`` (lower-case, one name per class)."""
    if not (isinstance(cls, type) and issubclass(cls, Planner)):
        raise TypeError(f"{cls!r} is not a Planner subclass")
    if not isinstance(cls.name, str) or not _NAME.match(cls.name) or cls.name == "no_sparse":
        raise TypeError(f"planner {cls.__name__} needs a lower-case 'name' (letters, digits, _), got {cls.name!r}")
    if not isinstance(cls.label, str) or not cls.label:
        raise TypeError(f"planner '{cls.name}' needs a 'label' for reports")
    if cls.colour is not None and not re.match(r"^#[0-9a-fA-F]{6}$", str(cls.colour)):
        raise TypeError(f"planner '{cls.name}' colour must be '#rrggbb', got {cls.colour!r}")
    unknown = sorted(set(cls.arm_touch_options) - set(_options_of(cls)))
    if unknown:
        raise TypeError(f"planner '{cls.name}' arm_touch_options name no option of it: {', '.join(unknown)}")
    known = _PLANNERS.get(cls.name)
    if known is not None and known.__qualname__ != cls.__qualname__:
        raise TypeError(f"planner name '{cls.name}' is taken by {known.__module__}.{known.__qualname__}")
    _PLANNERS[cls.name] = cls
    return cls


def planner_names() -> tuple[str, ...]:
    """Every registered planner's name: the built-ins in report order, then plug-ins in the order they loaded."""
    return tuple(_PLANNERS)


def planner_class(name: str) -> type[Planner]:
    """The class registered as ``name``; ProbeMDEError naming the known ones otherwise."""
    try:
        return _PLANNERS[name]
    except (KeyError, TypeError):
        raise ProbeMDEError(f"unknown planner {shown(name)} (expected one of {', '.join(_PLANNERS)})") from None


def _options_of(cls: type) -> list[str]:
    return [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "mask")]


def planner_options(name: str) -> list[str]:
    """The keyword options ``make_planner(name, ...)`` accepts (``mask`` and the planner's own)."""
    return ["mask"] + _options_of(planner_class(name))


def needs_ensemble(name: str) -> bool:
    """Whether planner ``name`` predicts with an ensemble of its own (``bind`` one before it selects)."""
    return planner_class(name).predicts_itself


def uncertainty_free_names() -> tuple[str, ...]:
    return tuple(n for n, c in _PLANNERS.items() if c.uncertainty_free)


def uncertainty_guided_names() -> tuple[str, ...]:
    return tuple(n for n, c in _PLANNERS.items() if not c.uncertainty_free)


def planner_label(name: str) -> str:
    """The report label of a registered planner, else ``name`` itself."""
    cls = _PLANNERS.get(name)
    return cls.label if cls is not None else name


def planner_colour(name: str) -> str | None:
    cls = _PLANNERS.get(name)
    return cls.colour if cls is not None else None


def arm_touch_options(name: str) -> dict[str, Any]:
    """``make_planner(name, ...)`` options for arm touches (the planner's ``arm_touch_options``)."""
    return dict(planner_class(name).arm_touch_options)


def with_arm_touch_options(planner_config: dict[str, dict], strategies: Iterable[str]) -> dict[str, dict]:
    """``planner_config`` (strategy -> options) with each planner's arm-touch options under the ones it gives."""
    out = {n: dict(o) for n, o in planner_config.items()}
    for n in strategies:
        if n in _PLANNERS and arm_touch_options(n):
            out[n] = {**arm_touch_options(n), **out.get(n, {})}
    return out


def make_planner(name: str, **config: Any) -> Planner:
    """The planner called ``name`` with its options, e.g. mask=, step_size=."""
    cls = planner_class(name)
    allowed = planner_options(name)
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ProbeMDEError(f"planner '{name}' has no option {', '.join(unknown)} "
                            f"(options: {', '.join(allowed)})")
    params = inspect.signature(cls.__init__).parameters
    for key, value in config.items():
        _check_option(name, params[key], value)
    return cls(**config)


#: what an option's default says its values must be: (test, what to call it)
_OPTION_KINDS = {bool: (lambda v: isinstance(v, bool), "true or false"),
                 int: (is_int, "an integer"), float: (is_number, "a finite number"),
                 str: (lambda v: isinstance(v, str), "a string")}


def _check_option(planner: str, param: inspect.Parameter, value: object) -> None:
    """ProbeMDEError naming the option when ``value`` is not of the kind its default is (a finite number for a
    float, an int for an int, ...; None or a finite number for an optional float). Options without a scalar
    default (masks, ensembles) are the callers' own objects and pass."""
    default = param.default
    kind = type(default) if type(default) in _OPTION_KINDS else (
        float if default is None and "float" in str(param.annotation) else None)
    if kind is None or (default is None and value is None):
        return
    test, what = _OPTION_KINDS[kind]
    if not test(value) or (kind is int and abs(int(value)) > INT64_MAX):
        raise ProbeMDEError(f"planner '{planner}' option {param.name} = {shown(value)} is not {what} "
                            f"(default {default!r})")
