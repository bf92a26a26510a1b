"""The ``probemde`` command line: one subcommand module per job, discovered in this package.

Each module ``probemde_nodes.cli.<name>`` defines ``register(subparsers)``, which adds its
parser and sets ``func`` to a callable ``(args) -> int``. User errors (ProbeMDEError) print as
one line and exit 2; Ctrl-C exits 130 (a stop signal 128 + its number). Neither dumps a traceback. Python
warnings print as one ``warning: ...`` line each, without file and line.
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import warnings

from probemde_core import __version__
from probemde_core.errors import ProbeMDEError

#: Subcommands in the order --help lists them (the README's command table); modules not listed follow.
ORDER = ("scene", "generate", "import", "train", "benchmark", "probe", "session", "eval", "replay", "bag")
_HELPERS = {"common", "__main__"}


def _module_names() -> list[str]:
    found = {m.name.rstrip("_") for m in pkgutil.iter_modules(__path__) if m.name not in _HELPERS}
    return [n for n in ORDER if n in found] + sorted(found - set(ORDER))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; given the command line, only the named subcommand's module is imported (the others pull in
    torch and friends, seconds before a --help or an argument error could be printed)."""
    parser = argparse.ArgumentParser(
        prog="probemde",
        description="ProbeMDE: uncertainty-guided active proprioception for monocular depth estimation.",
        epilog="Run 'probemde COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"probemde {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    names = _module_names()
    command = next((a for a in argv or [] if not a.startswith("-")), None)
    for name in [command] if command in names else names:
        # 'import' is a Python keyword, so that module is import_.py
        mod = importlib.import_module(f"{__name__}.{name}_" if name == "import" else f"{__name__}.{name}")
        mod.register(sub)
    return parser


def print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """warnings.showwarning for the command line: a warning is a note to the user, one ``warning:`` line on
    stderr, not a source location."""
    print(f"warning: {message}", file=file or sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():        # the hook is undone on return (main may run inside another program)
        warnings.showwarning = print_warning
        return _run(argv)


def _run(argv: list[str]) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ProbeMDEError as exc:
        print(f"probemde {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:       # a session's stop signal carries its exit code (128 + the signal)
        print(f"probemde {args.command}: interrupted", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except OSError as exc:  # disk full, permission denied ... in places not wrapped by core
        where = f" '{exc.filename}'" if getattr(exc, "filename", None) else ""
        print(f"probemde {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
