"""Helpers for tests of every layer (core, cli, ros). Nothing here imports rclpy or probemde_nodes.

ROS helpers (a test-side graph, node processes, an isolated domain) are in ros/rosgraph.py; bags of real
rclpy-serialized messages for the cli and ros layers are in rclpy_bags.py.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from probemde_core.checkpoint import save_checkpoint, write_ensemble_index
from probemde_core.exhaustive import ProbeSet
from probemde_core.grid_planner import exhaustive_grid
from probemde_core.render import render_frame
from probemde_core.scene import AirwayScene
from probemde_core.sparse import DEPTH_ENCODING
from probemde_core.unet import DepthUNet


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
