"""Shared pytest setup: quiet progress bars and a bounded thread count on small CI machines."""
import os

os.environ.setdefault("PROBEMDE_NO_PROGRESS", "1")

import torch  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
