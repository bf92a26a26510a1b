"""Locating and reading the project's YAML configuration (config/ at the repository root)."""
from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from .errors import ProbeMDEError

CONFIG_ENV = "PROBEMDE_CONFIG_DIR"


PACKAGE = "probemde_core"


@lru_cache(maxsize=None)
def config_dir() -> Path:
    """The config/ directory: $PROBEMDE_CONFIG_DIR, else the checkout this package lives in, else the installed
    share/probemde_core/config (found with ament_index, or under the install prefix this module lives in)."""
    env = os.environ.get(CONFIG_ENV)
    if env:
        p = Path(env)
        if not p.is_dir():
            raise ProbeMDEError(f"{CONFIG_ENV}={env} is not a directory")
        return p
    here = Path(os.path.realpath(__file__)).parent
    # in a checkout, src/probemde_core/config links to the repository's config/: resolved, so that its parent is
    # the repository root (urdf/, docs/)
    checkout = [(parent / "config").resolve() for parent in here.parents]
    for candidate in checkout + _installed_config_dirs(here):
        if (candidate / "dataset.yaml").is_file():
            return candidate
    raise ProbeMDEError(
        "cannot find the ProbeMDE config/ directory; set PROBEMDE_CONFIG_DIR to the repository's config/"
    )


def _installed_config_dirs(here: Path) -> list[Path]:
    """share/probemde_core/config of an installed package: ament_index's prefix, then the module's own prefix."""
    return _installed_dirs(here, "config")


def package_data_dirs(folder: str) -> list[Path]:
    """Where the package's own ``folder`` (e.g. 'urdf') may be: the checkout's, then the installed
    share/probemde_core/<folder> (as _installed_config_dirs); each one that exists, in that order."""
    here = Path(os.path.realpath(__file__)).parent
    candidates = [(parent / folder).resolve() for parent in here.parents] + _installed_dirs(here, folder)
    return list(dict.fromkeys(c for c in candidates if c.is_dir()))


def _installed_dirs(here: Path, folder: str) -> list[Path]:
    """share/probemde_core/<folder> of an installed package: ament_index's prefix, then the module's own prefix."""
    found = []
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:  # the core runs without ROS; the prefix walk below still finds a pip/colcon install
        pass
    else:
        try:
            found.append(Path(get_package_share_directory(PACKAGE)) / folder)
        except (LookupError, ValueError, OSError):  # not found, or AMENT_PREFIX_PATH unset
            pass
    # <prefix>/lib/pythonX.Y/site-packages/probemde_core -> <prefix>/share/probemde_core/config
    found += [parent / "share" / PACKAGE / folder for parent in here.parents]
    return found


def load_yaml(name: str, directory: Path | None = None) -> dict[str, Any]:
    """Read config/<name> (e.g. 'dataset.yaml', 'profiles/cpu.yaml') as a dict; ``directory`` replaces config/."""
    path = (config_dir() if directory is None else Path(directory)) / name
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ProbeMDEError(f"config file '{path}' does not exist") from None
    except yaml.YAMLError as exc:
        raise ProbeMDEError(f"config file '{path}' is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ProbeMDEError(f"config file '{path}' must hold a mapping")
    return data


def split_seed_ranges() -> dict[str, tuple[int, int]]:
    """Half-open scene-seed ranges per split, checked to be disjoint."""
    ranges = {k: (int(v[0]), int(v[1])) for k, v in load_yaml("dataset.yaml")["seed_ranges"].items()}
    spans = sorted(ranges.values())
    for (a0, a1), (b0, _) in zip(spans, spans[1:]):
        if b0 < a1:
            raise ProbeMDEError("config/dataset.yaml: seed_ranges overlap")
    return ranges


def demo_seeds() -> tuple[int, ...]:
    """The fixed, documented list of scenes the demo and the README's example sessions use, first one first."""
    seeds = tuple(int(s) for s in load_yaml("dataset.yaml").get("demo_seeds") or ())
    if not seeds:
        raise ProbeMDEError("config/dataset.yaml: demo_seeds is missing or empty")
    return seeds


def split_of_seed(seed: int) -> str | None:
    """The split whose seed range holds ``seed`` (None if none does)."""
    for name, (lo, hi) in split_seed_ranges().items():
        if lo <= seed < hi:
            return name
    return None
