"""Shared pytest setup for every layer (core, cli, ros): quiet progress bars, a bounded thread count on small CI
machines, Ray on loopback, and this folder on sys.path so tests import the shared helpers (``helpers``, ``rclpy_bags``)."""
import os
import sys
from pathlib import Path

os.environ.setdefault("PROBEMDE_NO_PROGRESS", "1")
# Ray's local instances and test clusters register their nodes at 127.0.0.1 (read when ray is imported): these
# machines may talk to the loopback range only, and a test must not reach out of it
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

import torch  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
