"""The ``probemde`` command line: one subcommand module per job, discovered in this package.

Each module ``probemde_nodes.cli.<name>`` defines ``register(subparsers)``, which adds its
parser and sets ``func`` to a callable ``(args) -> int``. User errors (ProbeMDEError) print as
one line and exit 2; Ctrl-C exits 130 (a stop signal 128 + its number). Neither dumps a traceback. Python
warnings print as one ``warning: ...`` line each, without file and line. ``--plugin MODULE`` (before the command,
repeatable) imports a module that registers planners, touch sensors or scene sources (probemde_core.plugins).
``--ros-args ... [--]`` is split off before argparse; a command that takes them has a ``ros_args`` default.
What follows a bare ``--`` is another command's arguments (``probemde run plan ... -- BENCHMARK_ARGS``): a command
that takes them has a ``passthrough`` default.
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
from probemde_core.plugins import PLUGINS_ENV, load_plugins, plugin_names

from ..ros_args import split_ros_args

#: Subcommands in the order --help lists them (the README's command table); modules not listed follow.
ORDER = ("scene", "generate", "import", "train", "benchmark", "probe", "session", "eval", "replay", "bag",
         "calibrate", "run", "compare")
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
    parser.add_argument("--plugin", metavar="MODULE", action="append", default=[],
                        help="import MODULE first: a Python module that registers its own planners, touch sensors "
                             "or scene sources (repeatable; also PROBEMDE_PLUGINS=mod1,mod2; a session's nodes load "
                             "them too)")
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
    pin_kernels_if_asked(argv)
    with warnings.catch_warnings():        # the hook is undone on return (main may run inside another program)
        warnings.showwarning = print_warning
        return _run(argv)


def pin_kernels_if_asked(argv: list[str]) -> None:
    """``--precision portable`` pins the CPU kernels (precision.PORTABLE_ENV), which torch fixes as it loads: before
    the arguments are parsed, since parsing some of them loads the planners and torch with them."""
    from probemde_core.precision import PORTABLE_ENV

    asked = any(a == "--precision=portable" or (a == "--precision" and nxt == "portable")
                for a, nxt in zip(argv, argv[1:] + [""]))
    if asked and "torch" not in sys.modules:
        os.environ.update(PORTABLE_ENV)


def split_plugins(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the modules of the ``--plugin`` options before the command, the command line without them)."""
    plugins, rest, i = [], [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--plugin" and i + 1 < len(argv):
            plugins.append(argv[i + 1])
            i += 2
            continue
        if a.startswith("--plugin="):
            plugins.append(a.split("=", 1)[1])
        elif not a.startswith("-") or a in ("--", "-h", "--help", "--version"):
            rest.extend(argv[i:])
            break
        else:
            rest.append(a)
        i += 1
    return plugins, rest


def _run(argv: list[str]) -> int:
    plugins, argv = split_plugins(argv)
    try:
        names = load_plugins(plugin_names(plugins))
    except ProbeMDEError as exc:
        print(f"probemde: error: {exc}", file=sys.stderr)
        return 2
    if names:
        os.environ[PLUGINS_ENV] = ",".join(names)       # the nodes a session starts load them too
    argv, ros_args = split_ros_args(argv)        # `... --ros-args ARGS [--]`: rcl's, not argparse's
    passed = argv[argv.index("--") + 1:] if "--" in argv else None      # `... -- ARGS`: another command's
    argv = argv[:argv.index("--")] if "--" in argv else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if passed is not None and not hasattr(args, "passthrough"):
        parser.error(f"'probemde {args.command}' takes no arguments after --")
    if passed is not None:
        args.passthrough = passed
    if ros_args and not hasattr(args, "ros_args"):
        parser.error(f"'probemde {args.command}' takes no --ros-args (probemde session passes them to its nodes)")
    if ros_args:
        args.ros_args = ros_args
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
