"""Plug-ins: Python modules a user names that add planners, touch sensors or scene sources by registering them when
imported (``@register_planner``, ``@register_touch_sensor``, ``@scene_source``).

They are named on the command line (``probemde --plugin MODULE ...``) or in ``PROBEMDE_PLUGINS`` (comma-separated
module names), which the command line sets for the nodes a session starts. A plug-in is code its user chose to
run, as an import is; nothing read from a bag, a dataset or a message ever names one.
"""
from __future__ import annotations

import importlib
import os
import re
from typing import Iterable

from .errors import ProbeMDEError

#: the environment variable naming the plug-in modules every process of a session loads
PLUGINS_ENV = "PROBEMDE_PLUGINS"
_MODULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")

__all__ = ["PLUGINS_ENV", "plugin_names", "load_plugins"]


def plugin_names(extra: Iterable[str] = ()) -> list[str]:
    """The modules of ``PROBEMDE_PLUGINS`` then ``extra``, each once, in order."""
    names = [n.strip() for n in os.environ.get(PLUGINS_ENV, "").split(",")] + [str(n).strip() for n in extra]
    return list(dict.fromkeys(n for n in names if n))


def load_plugins(names: Iterable[str]) -> list[str]:
    """Import each named module (what registers its planners, sensors and scenes); the names loaded."""
    loaded = []
    for name in names:
        if not _MODULE.match(name):
            raise ProbeMDEError(f"plug-in {name!r} is not a Python module name (e.g. my_lab.planners)")
        try:
            importlib.import_module(name)
        except ProbeMDEError:
            raise
        except ModuleNotFoundError as exc:
            raise ProbeMDEError(f"plug-in '{name}' not found ({exc}); is its folder on PYTHONPATH?") from None
        except Exception as exc:      # a plug-in's own bug: one line naming it, not our traceback
            raise ProbeMDEError(f"plug-in '{name}' failed to load: {type(exc).__name__}: {exc}") from None
        loaded.append(name)
    return loaded
