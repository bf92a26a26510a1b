"""Are one prediction's bits the same on other CPU kernels? The shipped default's prediction (depth, variance U,
dU/dS) of a fixed image and sparse set at 128x128, hashed, and its time (the median of ``--repeats``), in one
precision; run it under different kernel caps and thread counts and compare the hashes (docs/BENCHMARKS.md,
"A GPU path and rows across CPUs"):

    python -m bench.portable --precision portable
    MKL_ENABLE_INSTRUCTIONS=AVX2 python -m bench.portable --precision portable --threads 2
    python -m bench.portable --precision fp32
"""
from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", choices=("fp32", "portable"), default="portable",
                    help="fp32 (torch's kernels) or portable (fp32, kernels pinned; default)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--repeats", type=int, default=3, help="timed predictions after one warm-up (default 3)")
    args = ap.parse_args(argv)
    if args.precision == "portable":           # before torch loads: the kernels are chosen then
        from probemde_core.precision import pin_portable_kernels

        pin_portable_kernels()
    import numpy as np
    import torch

    from probemde_core.model.ensemble import Ensemble

    torch.set_num_threads(args.threads)
    ensemble = Ensemble.load("standard", precision=args.precision)
    rng = np.random.default_rng(0)
    rgb = (rng.random((128, 128, 3)) * 255).astype(np.uint8)
    touched = np.array([[50.0, 40.0, 0.02], [80.0, 90.0, 0.015], [20.0, 100.0, 0.03]])
    prediction = ensemble.predict(rgb, touched)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        prediction = ensemble.predict(rgb, touched)
        times.append(time.perf_counter() - t0)
    digest = hashlib.sha256()
    for a in (prediction.depth, prediction.variance, prediction.gradient):
        digest.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    print(f"precision {args.precision}, {args.threads} thread(s), CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}: hash {digest.hexdigest()[:16]}, "
          f"{statistics.median(times) * 1e3:.0f} ms a prediction with its gradient (median of {args.repeats})")
    print("reproduce: python -m bench.portable " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
