"""The GPU path, checked and timed in one prepared run: on --device, the shipped default ensemble's prediction
(depth, variance, the gradient the planner follows), look-ahead's candidate scores and one training step of a
member equal the CPU's in fp32 within a stated tolerance; then the paper profile (widths 64-128-256, K = 3,
512x512) is timed there: the planning step, a look-ahead iteration, training samples per second.

    python -m bench.gpu_check [--device cuda] [--weights default] [--resolution 512] [--repeats 5] \
        [--tolerance 1e-3] [--batch 8]

A difference is max |device - cpu| over max |cpu| of each array. With --device cpu the CPU is compared with
itself (the differences must then be 0) and the profile is timed on the CPU: the suite runs it so at a small
--resolution, so the script is known to work before a GPU is lent. Exit status 1 when a check fails.
"""
from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np
import torch

from probemde_core.model.ensemble import Ensemble
from probemde_core.model.sparse import DEPTH_ENCODING, sparse_map
from probemde_core.model.unet import DepthUNet
from probemde_core.planning import make_planner
from probemde_core.sensing.ground_truth import GroundTruthSensor
from probemde_core.training.losses import scale_invariant_loss

PAPER_WIDTHS = (64, 128, 256)
#: the validation scene the comparison renders (never a test scene)
SCENE = 100000


def _diff(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = float(np.nanmax(np.abs(a))) or 1.0
    return float(np.nanmax(np.abs(a - b))) / scale


def _touches(depth: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n exact touches (u, v, depth_m) at valid pixels."""
    v, u = np.nonzero(np.isfinite(depth))
    pick = rng.choice(len(u), n, replace=False)
    return np.stack([u[pick], v[pick], depth[v[pick], u[pick]]], 1).astype(np.float64)


def compare(device: str, weights: str = "default") -> dict[str, float]:
    """The differences between the CPU and ``device`` (fp32) on one validation scene, with ``weights``."""
    cpu, dev = Ensemble.load(weights, precision="fp32"), Ensemble.load(weights, device=device, precision="fp32")
    w, h = cpu.resolution
    frame = GroundTruthSensor().render(SCENE, w, h)
    depth = np.asarray(frame.depth, dtype=np.float64)
    points = _touches(depth, 10, np.random.default_rng(0))
    a, b = (e.predict(frame.rgb, points, gradient=True) for e in (cpu, dev))
    out = {"depth": _diff(a.depth, b.depth), "variance": _diff(a.variance, b.variance),
           "gradient dU/dS": _diff(a.gradient, b.gradient), "U_total": _diff(a.u_total, b.u_total)}
    scores = []
    for ens, pred in ((cpu, a), (dev, b)):
        planner = make_planner("lookahead")
        planner.bind(ens)
        planner.select(pred, None, 5, np.random.default_rng(0))
        scores.append(planner.last_scores)
    out["look-ahead scores"] = _diff(*scores)
    out["training step: loss, gradients"] = _training_step_diff(cpu.members[0], device, frame, points)
    return out


def _training_step_diff(member: DepthUNet, device: str, frame, points: np.ndarray) -> float:
    """One scale-invariant loss and its parameter gradients on the CPU and on ``device`` from the same weights."""
    h, w = np.shape(frame.depth)
    rgb = torch.from_numpy(np.asarray(frame.rgb, dtype=np.float32) / 255.0).permute(2, 0, 1)[None]
    sparse = torch.from_numpy(sparse_map(points, w, h)[None, None].astype(np.float32))
    gt = torch.from_numpy(np.asarray(frame.depth, dtype=np.float32))[None, None]
    grads = []
    for where in ("cpu", device):
        model = copy.deepcopy(member).to(where).train().requires_grad_(True)
        loss = scale_invariant_loss(model(rgb.to(where), sparse.to(where)), gt.to(where))
        loss.backward()
        grads.append([float(loss.detach())] + [p.grad.detach().cpu().numpy() for p in model.parameters() if p.grad is not None])
    return max(_diff(x, y) for x, y in zip(grads[0], grads[1]))


def _time(fn, repeats: int, device: str) -> float:
    """Median seconds of ``repeats`` calls after one warm-up (kernels chosen, caches filled)."""
    def synced():
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    synced()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        synced()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def profile_timings(device: str, resolution: int, repeats: int, batch: int) -> dict[str, float]:
    """The paper profile (random weights, K = 3) at ``resolution`` on ``device``: seconds per planning step and
    per look-ahead iteration, training samples per second."""
    members = []
    for k in range(3):
        torch.manual_seed(k)
        members.append(DepthUNet(PAPER_WIDTHS, init_log_depth=-3.0 + 0.1 * k))
    ens = Ensemble(members, {"resolution": [resolution, resolution], "depth_encoding": DEPTH_ENCODING},
                   device=device, precision="fp32")
    rng = np.random.default_rng(0)
    rgb = (rng.random((resolution, resolution, 3)) * 255).astype(np.uint8)
    pts = np.stack([rng.uniform(0, resolution - 1, 25), rng.uniform(0, resolution - 1, 25),
                    rng.uniform(0.01, 0.1, 25)], 1)
    step = _time(lambda: ens.predict(rgb, pts, gradient=True), repeats, device)
    prediction = ens.predict(rgb, pts, gradient=True)
    planner = make_planner("lookahead")
    planner.bind(ens)
    look = _time(lambda: planner.select(prediction, None, 5, np.random.default_rng(0)), repeats, device)
    model = DepthUNet(PAPER_WIDTHS).to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    x = torch.rand(batch, 3, resolution, resolution, device=device)
    s = torch.full((batch, 1, resolution, resolution), -1.0, device=device)
    gt = torch.rand(batch, 1, resolution, resolution, device=device) * 0.09 + 0.01

    def train_step():
        opt.zero_grad()
        scale_invariant_loss(model(x, s), gt).backward()
        opt.step()
    return {"planning step s": step, "look-ahead iteration s": look,
            "training samples/s": batch / _time(train_step, repeats, device)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gpu_check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda", help="the device checked against the CPU (default: cuda)")
    ap.add_argument("--weights", default="default",
                    help="the ensemble compared (a shipped name or a directory; default: default, 128x128)")
    ap.add_argument("--resolution", type=int, default=512, help="square size of the timed profile (default: 512)")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per figure, median reported (default: 5)")
    ap.add_argument("--tolerance", type=float, default=1e-3,
                    help="largest relative difference accepted (default: 1e-3; 0 with --device cpu)")
    ap.add_argument("--batch", type=int, default=8, help="training batch of the timed step (default: 8)")
    args = ap.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("no CUDA device here: run with --device cpu to check the script itself", file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "cpu"
    tolerance = 0.0 if args.device == "cpu" else args.tolerance
    print(f"# {args.device} ({name}) against the CPU, fp32, torch {torch.__version__}; ensemble {args.weights} on "
          f"validation scene {SCENE}")
    print("| compared | max relative difference | within |\n| --- | ---: | --- |")
    ok = True
    for what, d in compare(args.device, args.weights).items():
        good = d <= tolerance
        ok &= good
        print(f"| {what} | {d:.2e} | {'yes' if good else 'NO'} (tolerance {tolerance:g}) |")
    print(f"\n# paper profile {'-'.join(map(str, PAPER_WIDTHS))}, K = 3, {args.resolution}x{args.resolution}, fp32, "
          f"on {args.device}")
    print("| figure | value |\n| --- | ---: |")
    for what, v in profile_timings(args.device, args.resolution, args.repeats, args.batch).items():
        print(f"| {what} | {v:.4g} |")
    print(f"\n{'all checks passed' if ok else 'a check FAILED'}")
    print(f"reproduce: python -m bench.gpu_check --device {args.device} --weights {args.weights} "
          f"--resolution {args.resolution} "
          f"--repeats {args.repeats} --tolerance {args.tolerance:g} --batch {args.batch}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
