"""One planning step (K=3 members forward + dU_total/dS) of the paper-size network (widths 64-128-256) at 256x256
and 512x512, by execution path, in one run: the bf16 and fp32 per-member loops (precision ``auto`` picks bf16 where
the CPU has native bf16), channels_last, and ``torch.compile`` (on a CPU
with native bf16 also the bf16 loop with channels_last and compiled); and the fraction of this CPU's floor each
reaches (conv FLOPs of the step over the FLOP/s of a large fp32 matmul).

    python -m bench.planning_step [--sizes 256,512] [--repeats 3] [--bf16-up-to 256] [--no-compile]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn

from probemde_core.model.ensemble import Ensemble
from probemde_core.precision import native_bf16
from probemde_core.model.sparse import DEPTH_ENCODING
from probemde_core.model.unet import DepthUNet

PAPER_WIDTHS = (64, 128, 256)
#: a path whose first call takes longer than this is timed by that call alone
SLOW_S = 30.0


def _timeit(fn, repeats: int) -> dict:
    """Min and median seconds of ``repeats`` calls of ``fn``, after two warm-up calls (oneDNN primitives, JIT)."""
    fn()
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return {"min_s": min(ts), "median_s": float(np.median(ts))}


def matmul_flops_per_s(n: int = 2048, repeats: int = 5) -> float:
    """FLOP/s of an n x n fp32 matmul, best of ``repeats``: the rate a well-blocked kernel gets on this CPU."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = min(_seconds(lambda: a @ b) for _ in range(repeats))
    return 2 * n ** 3 / best


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def conv_flops(model: nn.Module, rgb: torch.Tensor, sparse: torch.Tensor) -> float:
    """FLOPs (2 per multiply-add) of every convolution in one forward pass of ``model``."""
    total = [0.0]

    def hook(module, inputs, output):
        k = module.kernel_size[0] * module.kernel_size[1]
        if isinstance(module, nn.ConvTranspose2d):
            macs = inputs[0].numel() * module.out_channels // module.groups * k
        else:
            macs = output.numel() * module.in_channels // module.groups * k
        total[0] += 2.0 * macs

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
    with torch.no_grad():
        model(rgb, sparse)
    for h in handles:
        h.remove()
    return total[0]


def variants(members: list[DepthUNet], cfg: dict, compile_members: bool) -> dict:
    """label -> a factory of the Ensemble for that execution path (built when measured)."""
    def channels_last(precision: str):
        return lambda: Ensemble(_copies(members), cfg, precision=precision, channels_last=True)

    def compiled(precision: str):
        return lambda: Ensemble([torch.compile(m) for m in _copies(members)], cfg, precision=precision,
                                channels_last=False)

    # the plain paths as they ran before the Ensemble took channels_last by itself at this size (the 1x rows)
    out = {"bf16 loop": lambda: Ensemble(members, cfg, precision="bf16", channels_last=False),
           "fp32 loop": lambda: Ensemble(members, cfg, precision="fp32", channels_last=False),
           "fp32 loop, channels_last": channels_last("fp32")}
    out["the default (precision auto, channels_last from 256 px)"] = lambda: Ensemble(_copies(members), cfg)
    if compile_members:
        out["fp32 loop, torch.compile"] = compiled("fp32")
    if native_bf16("cpu"):              # where bf16 is native, its own faster layouts are the ones to try
        out["bf16 loop, channels_last"] = channels_last("bf16")
        if compile_members:
            out["bf16 loop, torch.compile"] = compiled("bf16")
    return out


def _copies(members: list[DepthUNet]) -> list[DepthUNet]:
    copies = []
    for m in members:
        c = DepthUNet(m.widths)
        c.load_state_dict(m.state_dict())
        copies.append(c.eval())
    return copies


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.planning_step", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="256,512", help="square resolutions (default: 256,512)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per figure (the minimum is reported)")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant")
    ap.add_argument("--bf16-up-to", type=int, default=256, help="largest size the bf16 loop runs at (without "
                    "native bf16 one 512x512 step would take many minutes; default: 256)")
    args = ap.parse_args(argv)
    peak = matmul_flops_per_s()
    print(f"# planning step, paper widths {'-'.join(map(str, PAPER_WIDTHS))}, K=3 (torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads); fp32 matmul rate {peak / 1e9:.1f} GFLOP/s")
    print("| resolution | path | step [ms] | vs bf16 loop | conv GFLOP per step | share of the floor |")
    print("| --- | --- | --- | --- | --- | --- |")
    for size in (int(s) for s in args.sizes.split(",")):
        members = []
        for k in range(3):
            torch.manual_seed(k)
            members.append(DepthUNet(PAPER_WIDTHS, init_log_depth=-3.0 + 0.1 * k).eval())
        cfg = {"resolution": [size, size], "depth_encoding": DEPTH_ENCODING}
        rng = np.random.default_rng(0)
        rgb = (rng.random((size, size, 3)) * 255).astype(np.uint8)
        pts = np.stack([rng.uniform(0, size - 1, 25), rng.uniform(0, size - 1, 25), rng.uniform(0.01, 0.1, 25)], 1)
        x, s = torch.rand(1, 3, size, size), torch.full((1, 1, size, size), -1.0)
        # forward of K members, and the gradient to S: about one forward's conv work again
        flops = 2 * sum(conv_flops(m, x, s) for m in members)
        base = None
        for label, make in variants(members, cfg, not args.no_compile).items():
            if label == "bf16 loop" and size > args.bf16_up_to:
                print(f"| {size}x{size} | {label} | not run (over --bf16-up-to {args.bf16_up_to}) | | | |", flush=True)
                continue
            ens = make()
            t0 = time.perf_counter()
            ens.predict(rgb, pts)                         # first call: oneDNN primitives, or the compile
            first = time.perf_counter() - t0
            # a path slower than SLOW_S per step is timed by that one call (bf16 without native support); a
            # compiled one never (its first call is the compilation)
            once = first > SLOW_S and not label.endswith("compile")
            t = first if once else _timeit(lambda: ens.predict(rgb, pts), args.repeats)["min_s"]
            base = t if base is None and label == "bf16 loop" else base
            note = f" (first call {first:.0f} s)" if label.endswith("compile") else ""
            note += " (one call)" if once else ""
            ratio = f"{base / t:.1f}x" if base else ""
            print(f"| {size}x{size} | {label}{note} | {t * 1e3:.0f} | {ratio} | {flops / 1e9:.1f} | "
                  f"{flops / t / peak * 100:.0f} % |", flush=True)
    print(f"reproduce: python -m bench.planning_step --sizes {args.sizes} --repeats {args.repeats} "
          f"--bf16-up-to {args.bf16_up_to}" + (" --no-compile" if args.no_compile else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
