"""Argument types and options shared by the subcommands."""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from tqdm import tqdm

from probemde_core.errors import ProbeMDEError
from probemde_core.validation import MAX_SEED

#: Largest count any option takes (iterations, probes, scenes, jobs ...): far beyond any run, within the nodes'
#: 32-bit integer parameters
MAX_COUNT = 2**31 - 1


def _number(text: str, cast, valid, what: str):
    """Parse ``text`` with ``cast`` and check ``valid``; an argparse error that names ``what`` otherwise."""
    try:
        value = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got '{_short(text)}'") from None
    if not valid(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {_short(str(value))}")
    return value


def _short(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters for an error line."""
    return text if len(text) <= limit else text[:limit - 3] + "..."


def positive_int(text: str) -> int:
    return _number(text, int, lambda v: 0 < v <= MAX_COUNT, f"a positive integer up to {MAX_COUNT}")


def non_negative_int(text: str) -> int:
    return _number(text, int, lambda v: 0 <= v <= MAX_COUNT, f"an integer from 0 to {MAX_COUNT}")


def view_index(text: str) -> int:
    """A camera view index within a scene (32-bit, as the nodes' view parameter)."""
    return _number(text, int, lambda v: 0 <= v <= MAX_SEED, f"a view index from 0 to {MAX_SEED}")


def positive_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a positive number")


def non_negative_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number")


def probability(text: str) -> float:
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a number from 0 to 1")      # NaN fails too
#: Largest image side the renderer is asked for (sphere tracing cost grows with the pixel count).
MAX_RESOLUTION = 4096


def seed(text: str) -> int:
    """A scene or generator seed (the nodes' seed parameters are 32-bit: 0 .. MAX_SEED)."""
    return _number(text, int, lambda v: 0 <= v <= MAX_SEED, f"a seed from 0 to {MAX_SEED}")


#: what --device takes: the CPU, or a CUDA GPU (the first, or number N); 'auto' where a command allows it
DEVICE_FORMS = "cpu, cuda or cuda:N"


def device(text: str) -> str:
    """A torch device name: cpu, cuda or cuda:N (whether a GPU is there is checked when the command runs,
    check_device; importing torch here would slow every --help)."""
    name = text.strip().lower()
    index = name[5:] if name.startswith("cuda:") else "0"
    if name not in ("cpu", "cuda") and not (name.startswith("cuda:") and index.isdigit() and int(index) < 64):
        raise argparse.ArgumentTypeError(f"expected a device ({DEVICE_FORMS}), got '{_short(text)}'")
    return name


def check_device(name: str) -> None:
    """ProbeMDEError when ``name`` is a CUDA device and no CUDA GPU (or not that many) is available."""
    if not name.startswith("cuda"):
        return
    import torch
    from probemde_core.errors import ProbeMDEError

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    index = int(name[5:]) if name.startswith("cuda:") else 0
    if index >= count:
        raise ProbeMDEError(f"--device {name} was asked for but " + (
            "no CUDA GPU is available" if count == 0 else f"only {count} CUDA GPU(s) are available"))


def field_of_view(text: str) -> float:
    """A horizontal field of view in degrees, strictly between 1 and 179 (what a pinhole camera can have)."""
    return _number(text, float, lambda v: math.isfinite(v) and 1.0 < v < 179.0,
                   "a field of view between 1 and 179 degrees")


def resolution(text: str) -> tuple[int, int]:
    """'128' or '160x128' (width x height) -> (width, height)."""
    parts = text.lower().split("x")
    try:
        w, h = (int(parts[0]), int(parts[0])) if len(parts) == 1 else (int(parts[0]), int(parts[1]))
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f"expected a resolution like 128 or 160x128, got '{text}'") from None
    if len(parts) > 2 or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive resolution like 128 or 160x128, got '{text}'")
    if max(w, h) > MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(f"resolution {w}x{h} is larger than {MAX_RESOLUTION} pixels a side")
    return w, h


def seed_range(text: str) -> tuple[int, int]:
    """'A:B' -> half-open range (A, B) with A < B."""
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a seed range A:B, got '{_short(text)}'") from None
    if a < 0 or b <= a or b > MAX_SEED + 1:
        raise argparse.ArgumentTypeError(f"seed range A:B needs 0 <= A < B <= {MAX_SEED + 1}, got '{_short(text)}'")
    return a, b


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="PATH", type=Path, default=None,
                        help="also write the results as JSON to PATH")


def add_scene_options(parser: argparse.ArgumentParser, flag: str = "--kind", many_meshes: bool = False) -> None:
    """The scene source the seeds are drawn from: ``flag`` names a scene spec (sim.scene), ``--mesh FILE`` the
    views of a triangle-mesh airway (repeatable with ``many_meshes``: see :func:`scene_specs`); read them with
    :func:`scene_spec`."""
    parser.add_argument(flag, dest="scene_kind", default="airway", metavar="SPEC",
                        help="scene source the seeds are drawn from: a kind (default airway, the procedural airway; "
                             "mesh, the shipped branching airway mesh; a --plugin module may add its own) or a spec "
                             "KIND:SOURCE?key=value such as mesh:airway.stl?units=m&frame=RAS")
    parser.add_argument("--mesh", type=Path, default=None, metavar="FILE", action="append" if many_meshes else "store",
                        help="draw the scenes as views along the lumen of this airway mesh (STL, OBJ or PLY, e.g. a "
                             "CT segmentation exported from 3D Slicer); same as --kind mesh:FILE"
                             + ("; repeat it for several meshes, which take the scenes of each split in turn"
                                if many_meshes else ""))
    parser.add_argument("--mesh-units", choices=("mm", "m"), default="mm",
                        help="units of the mesh file's coordinates (default mm, as 3D Slicer exports)")
    parser.add_argument("--mesh-frame", choices=("LPS", "RAS"), default="LPS",
                        help="anatomical frame of the mesh file's coordinates (default LPS, 3D Slicer's default)")


def scene_spec(args: argparse.Namespace) -> str:
    """The scene spec of :func:`add_scene_options`' options (a mesh path made absolute: nodes may run elsewhere)."""
    (spec,) = scene_specs(args)
    return spec


def scene_specs(args: argparse.Namespace) -> list[str]:
    """The scene specs of :func:`add_scene_options`' options: one, or one per ``--mesh`` where it repeats."""
    meshes = getattr(args, "mesh", None)
    if meshes is None:
        return [args.scene_kind]
    if args.scene_kind != "airway":
        raise ProbeMDEError("give either --mesh or a scene spec, not both")
    specs = []
    for mesh in meshes if isinstance(meshes, list) else [meshes]:
        path = Path(mesh).expanduser().resolve()
        if "?" in str(path):
            raise ProbeMDEError(f"mesh path {path} contains '?', which a scene spec cannot carry: rename the file")
        specs.append(f"mesh:{path}?units={args.mesh_units}&frame={args.mesh_frame}")
    return specs


def progress(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it", disable=None):
    """A tqdm bar on stderr; hidden when PROBEMDE_NO_PROGRESS is set (logs, CI) or stderr is not a terminal (a
    file or pipe would fill with the bar's redraws)."""
    if disable is None:
        disable = bool(os.environ.get("PROBEMDE_NO_PROGRESS")) or not _is_terminal(sys.stderr)
    return tqdm(iterable, total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=False, disable=disable)


def _is_terminal(stream) -> bool:
    """Whether ``stream`` is a terminal (False for a closed or replaced stream without isatty)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def add_engine_choice(p: argparse.ArgumentParser) -> None:
    """--engine local|ray and --address: where a command's independent tasks run (``engine.map_tasks``)."""
    from probemde_core.engine import ENGINES

    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="where the tasks run: 'local' (this machine's processes, default) or 'ray' (the actors "
                        "of a Ray cluster: --address, else RAY_ADDRESS, else a local instance on 127.0.0.1 sized "
                        "to --jobs)")
    p.add_argument("--address", metavar="HOST:PORT", default=None,
                   help="with --engine ray: the cluster to join, e.g. 10.0.0.5:6379 or 'auto' for the one `ray "
                        "start` runs on this machine (default: RAY_ADDRESS, else a local instance)")
