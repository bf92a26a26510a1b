"""Helpers for tests of every layer (core, cli, ros). Nothing here imports rclpy or probemde_nodes.

ROS helpers (a test-side graph, node processes, an isolated domain) are in ros/rosgraph.py; bags of real
rclpy-serialized messages for the cli and ros layers are in rclpy_bags.py.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from probemde_core.model.checkpoint import save_checkpoint, write_ensemble_index
from probemde_core.evaluation.exhaustive import ProbeSet
from probemde_core.planning.grid import exhaustive_grid
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_core.model.sparse import DEPTH_ENCODING
from probemde_core.metrics import METRIC_KEYS
from probemde_core.model.unet import DepthUNet


def tiny_ensemble(path: Path, resolution=(32, 32), members: int = 3, rgb_only: bool = True,
                  heteroscedastic: bool = False, index: dict | None = None) -> Path:
    """A small randomly initialised ensemble (+ RGB-only model unless ``rgb_only=False``) saved as real checkpoints;
    ``heteroscedastic`` members carry a log-variance head, ``index`` adds entries to ensemble.json."""
    path.mkdir(parents=True, exist_ok=True)
    stems = []
    for i in range(members + int(rgb_only)):
        torch.manual_seed(i)
        model = DepthUNet((4, 8, 8), sparse_channels=4, init_log_depth=math.log(0.04),
                          log_variance_head=heteroscedastic and i < members)
        stem = f"member{i}" if i < members else "rgb_only"
        save_checkpoint(path / stem, model, {"resolution": list(resolution), "depth_encoding": DEPTH_ENCODING,
                                             "seed": i})
        stems.append(stem)
    write_ensemble_index(path, stems[:members], stems[members] if rgb_only else None, dict(index or {}))
    return path


# -- the exhaustive protocol (tests/core/test_exhaustive.py, tests/cli/test_cli_exhaustive.py,
#    tests/ros/test_exhaustive_session.py) ------------------------------------------------------------

EXHAUSTIVE_SEED = 200001


def exhaustive_frame():
    """The 64x64 frame of the exhaustive tests' scene."""
    return render_frame(AirwayScene.from_seed(EXHAUSTIVE_SEED), 64, 64)


def hand_probes(frame, n=60) -> ProbeSet:
    """A probe set as an exhaustive session would record it, but with ground-truth depths on a valid-pixel grid."""
    valid = np.isfinite(frame.depth) & (frame.depth > 0)
    px = exhaustive_grid(valid, n)
    return ProbeSet(rgb=frame.rgb, camera=frame.camera, uv=px.astype(np.float64),
                    depth_m=frame.depth[px[:, 1], px[:, 0]].astype(np.float64), source="hand-built")


# -- bags whose schemas name Python modules (tests of "a bag is data, never code") --------------------------

#: a package that announces every import of it: a bag's type names it, and nothing may import it
MARKER_PACKAGE = "probemde_marker_msgs"
#: type names a crafted bag gives: the message module of the marker package, and an IDLE-like 'module/function'
CRAFTED_TYPES = (f"{MARKER_PACKAGE}/msg/Thing", f"{MARKER_PACKAGE}/pyshell/main")


def marker_package(root: Path) -> Path:
    """Write the marker package under ``root`` (to go on sys.path or PYTHONPATH): any import of it, its ``msg`` or
    its ``pyshell`` module appends the module's name to the returned file, which does not exist until then."""
    pkg = root / MARKER_PACKAGE
    (pkg / "msg").mkdir(parents=True)
    marker = root / "imported.txt"
    code = f"open({str(marker)!r}, 'a').write(__name__ + '\\n')\ndef main():\n    pass\n"
    for f in (pkg / "__init__.py", pkg / "msg" / "__init__.py", pkg / "pyshell.py"):
        f.write_text(code)
    return marker


def _cdr_string(text: str) -> bytes:
    raw = text.encode()
    return b"\x00\x01\x00\x00" + len(raw + b"\x00").to_bytes(4, "little") + raw + b"\x00"


def crafted_bag(path: Path, crafted: dict[str, str], messages: int = 3, string_topic: str | None = "/chatter") -> Path:
    """A ros2-profile .mcap file written with the mcap library: ``messages`` std_msgs/String on ``string_topic``
    (if any) and as many on each topic of ``crafted`` (topic -> the type name its schema gives, e.g. one of
    CRAFTED_TYPES), 10 ms apart."""
    from mcap.writer import CompressionType, Writer

    t0 = 1_700_000_000_000_000_000
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start(profile="ros2", library="a crafted bag")
        channels = {}
        for topic, type_name in (({string_topic: "std_msgs/msg/String"} if string_topic else {}) | crafted).items():
            schema = w.register_schema(type_name, "ros2msg", b"string data\n")
            channels[topic] = w.register_channel(topic, "cdr", schema)
        for k in range(messages):
            for j, channel in enumerate(channels.values()):
                w.add_message(channel, t0 + k * 10_000_000 + j, _cdr_string(f"message {k}"), t0 + k * 10_000_000 + j)
        w.finish()
    return path


# -- figures: checked by what they show, not by their header ------------------------------------------------

def figure_panels(path: Path, panels: tuple[int, int] = (1, 1)) -> tuple[np.ndarray, list[dict]]:
    """A written figure as an RGB array (H, W, 3) and, per cell of a ``panels`` (rows, cols) grid over it (row by
    row), its ``ink`` (share of pixels away from the background, the corner colour), ``colour`` (share of
    chromatic pixels: channels spread > 40, so data, not black axes and grey text) and ``colours`` (distinct)."""
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG", f"{path}: {im.format}, not a PNG"
        rgb = np.asarray(im.convert("RGB"), dtype=np.int16)
    background = rgb[0, 0]
    rows, cols = panels
    h, w = rgb.shape[0] // rows, rgb.shape[1] // cols
    cells = []
    for r in range(rows):
        for c in range(cols):
            cell = rgb[r * h:(r + 1) * h, c * w:(c + 1) * w].reshape(-1, 3)
            ink = np.abs(cell - background).max(axis=1) > 24
            chroma = (cell.max(axis=1) - cell.min(axis=1)) > 40
            cells.append({"ink": float(ink.mean()), "colour": float(chroma.mean()),
                          "colours": int(len(np.unique(cell, axis=0)))})
    return rgb.astype(np.uint8), cells


def assert_figure(path: Path, size_px: tuple[int, int] | None = None, panels: tuple[int, int] = (1, 1),
                  min_ink: float = 0.02, min_colour: float = 0.002, min_colours: int = 16,
                  size_tolerance: float = 0.3) -> np.ndarray:
    """Fail unless ``path`` is a PNG figure of about ``size_px`` (width, height; within ``size_tolerance``, as
    bbox_inches='tight' trims) whose every cell of the ``panels`` grid is drawn on: ``min_ink`` of it off the
    background, ``min_colour`` of it chromatic and ``min_colours`` distinct colours. Returns the RGB array."""
    rgb, cells = figure_panels(path, panels)
    if size_px is not None:
        (w, h), (got_h, got_w) = size_px, rgb.shape[:2]
        assert abs(got_w - w) <= size_tolerance * w and abs(got_h - h) <= size_tolerance * h, \
            f"{path}: {got_w}x{got_h} px, expected about {w}x{h}"
    for i, cell in enumerate(cells):
        where = f"{path}: panel {divmod(i, panels[1])} of {panels}"
        assert cell["ink"] >= min_ink, f"{where} is blank: {cell}"
        assert cell["colour"] >= min_colour and cell["colours"] >= min_colours, f"{where} shows no data: {cell}"
    return rgb


def run_doc(scenes, curves, seconds, **config):
    """A benchmark JSON's parts these tools read: per scene, every metric per iteration (AbsRel as given, the
    others derived from it), attempts, contacts and probing seconds."""
    metrics = [[{**{k: a / 3 for k in METRIC_KEYS}, "abs_rel": a, "rmse": a / 40} for a in curve] for curve in curves]
    attempts = [[5 * i for i in range(len(curve))] for curve in curves]
    return {"config": {"touch": "arm", **config},
            "per_scene": {"random": {"seeds": list(scenes), "metrics": metrics, "probing_s": seconds,
                                     "attempts": attempts, "contacts": [[n - n // 5 for n in a] for a in attempts]}}}
