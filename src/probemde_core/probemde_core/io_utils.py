"""Small file helpers: atomic writes so an interrupted job never leaves a half file behind."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

from .errors import ProbeMDEError

_UMASK = os.umask(0)
os.umask(_UMASK)


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) and check that we can write there; raise a clear error otherwise."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ProbeMDEError(f"output path '{p}' exists and is not a directory") from None
    except OSError as exc:
        raise ProbeMDEError(f"cannot create output directory '{p}': {exc.strerror}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ProbeMDEError(f"output directory '{p}' is not writable")
    return p


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``; on any failure remove the temporary file.

    Rename is atomic on POSIX, so readers see either the old file or the complete new one.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + dest.name + ".", suffix=".part", dir=dest.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)          # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, dest)
    except OSError as exc:
        _remove_quietly(tmp)
        raise ProbeMDEError(f"cannot write '{dest}': {exc.strerror or exc}") from None
    except BaseException:
        _remove_quietly(tmp)
        raise
    return dest


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically."""

    def _write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=2, sort_keys=False, allow_nan=True)
            fh.write("\n")

    return atomic_write(path, _write)


def read_json(path: str | os.PathLike, what: str = "JSON file") -> Any:
    """Read a JSON file or raise a ProbeMDEError naming the file and the problem."""
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise ProbeMDEError(f"{what} '{p}' does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ProbeMDEError(f"{what} '{p}' is not valid JSON ({exc})") from None
    except OSError as exc:
        raise ProbeMDEError(f"cannot read {what} '{p}': {exc.strerror}") from None


def _remove_quietly(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass
