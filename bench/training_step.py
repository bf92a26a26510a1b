"""One training step (forward, loss, backward, Adam) of a profile's member, by memory layout and precision, in one
run: is channels_last (the trainer's default, ``TrainSettings.channels_last``) faster than the contiguous layout?

Synthetic inputs of the profile's size and batch (no dataset needed); the median of ``--steps`` steps after one
warm-up, each configuration ``--repeats`` times, interleaved so that a slower minute hits all of them alike.

    python -m bench.training_step [--profiles cpu,standard] [--steps 6] [--repeats 2] [--threads 1]
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from probemde_core.precision import native_bf16
from probemde_core.training import settings_from_profile
from probemde_core.training.fit import _forward, _loss
from probemde_core.model.unet import DepthUNet

LAYOUTS = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last}


def step_seconds(profile: str, layout: str, bf16: bool, steps: int) -> float:
    """Median seconds of one training step of ``profile``'s member (fixed seed, synthetic batch)."""
    s = settings_from_profile(profile)
    h, w = s.resolution
    fmt = LAYOUTS[layout]
    torch.manual_seed(0)
    model = DepthUNet(s.widths, s.sparse_channels, **s.unet_options(s.heteroscedastic)).to(memory_format=fmt)
    rgb = torch.rand(s.batch_size, 3, h, w).contiguous(memory_format=fmt)
    sparse = torch.full((s.batch_size, 1, h, w), -1.0).contiguous(memory_format=fmt)
    gt = torch.rand(s.batch_size, 1, h, w) * 0.05 + 0.01
    opt = torch.optim.Adam(model.parameters(), lr=s.lr)
    times = []
    for _ in range(steps + 1):
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            outputs = _forward(model, rgb, sparse, s.heteroscedastic)
        loss = _loss(outputs, gt).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return float(np.median(times[1:]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profiles", default="cpu,standard",
                   help="comma-separated training profiles (default: cpu,standard)")
    p.add_argument("--steps", type=int, default=6, help="timed steps per configuration (default: 6)")
    p.add_argument("--repeats", type=int, default=2, help="rounds over all configurations (default: 2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    precisions = (True, False) if native_bf16() else (False,)
    configs = [(prof, lay, bf) for prof in a.profiles.split(",") for lay in LAYOUTS for bf in precisions]
    times: dict[tuple, list[float]] = {c: [] for c in configs}
    for _ in range(a.repeats):
        for c in configs:
            times[c].append(step_seconds(*c, a.steps))
    print(f"{platform.processor() or platform.machine()}, {a.threads} thread(s), torch {torch.__version__}")
    print("| profile | precision | contiguous, s/step | channels_last, s/step | ratio |")
    print("|---|---|---:|---:|---:|")
    for prof in a.profiles.split(","):
        for bf in precisions:
            plain, cl = (float(np.median(times[(prof, lay, bf)])) for lay in LAYOUTS)
            print(f"| {prof} | {'bf16' if bf else 'fp32'} | {plain:.3f} | {cl:.3f} | {plain / cl:.2f}x |")
    print(f"command: python -m bench.training_step --profiles {a.profiles} --steps {a.steps} --repeats {a.repeats} "
          f"--threads {a.threads}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
