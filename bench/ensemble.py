"""Benchmark of the MDE ensemble: training throughput per profile and planning-step latency.

    python -m bench.ensemble [--repeats N] [--threads T] [--skip-paper]
        [--accuracy DATA_DIR --weights ENSEMBLE_DIR] [--json PATH]

Training throughput: samples/s of a few Adam steps at each profile's resolution, widths, batch
and training precision (plus the other precision). Latency of one planning step = K=3 members
forward + dU_total/dS by autograd, at the cpu profile and at 512x512 (paper widths): a plain
per-member fp32 loop versus each batched path and bf16 autocast, in the same run. With
``--accuracy``, depth metrics of a trained ensemble in fp32 vs bf16 on the val split (0 and 25
random touches), to check that bf16 stays within 1 %.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

from probemde_core.model.ensemble import DEFAULT_BATCHED, DEFAULT_PRECISION, Ensemble
from probemde_core.training.losses import scale_invariant_loss
from probemde_core.precision import resolve_precision
from probemde_core.model.sparse import DEPTH_ENCODING
from probemde_core.training import settings_from_profile
from probemde_core.model.unet import DepthUNet, count_parameters


def _timeit(fn, repeats: int) -> dict:
    fn()  # warm-up (oneDNN primitive creation / JIT)
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return {"min_s": min(ts), "median_s": float(np.median(ts))}


def training_throughput(profile: str, precision: str, steps: int, batch: int | None = None) -> dict:
    """Samples/s of Adam steps on synthetic data at a profile's size (min-time step)."""
    s = settings_from_profile(profile)
    w, h = s.resolution
    b = batch or s.batch_size
    torch.manual_seed(0)
    model = DepthUNet(s.widths, s.sparse_channels, init_log_depth=-3.0)
    opt = torch.optim.Adam(model.parameters(), lr=s.lr)
    rgb = torch.rand(b, 3, h, w)
    sp = -torch.ones(b, 1, h, w)
    sp[:, :, ::9, ::9] = 0.5
    gt = torch.rand(b, 1, h, w) * 0.1 + 0.01

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = model(rgb, sp)
        loss = scale_invariant_loss(out, gt)
        opt.zero_grad()
        loss.backward()
        opt.step()

    t = _timeit(step, steps)
    return {"profile": profile, "resolution": [w, h], "widths": s.widths, "batch": b, "precision": precision,
            "parameters": count_parameters(model), "samples_per_s": b / t["min_s"],
            "samples_per_s_median": b / t["median_s"]}


def planning_latency(resolution: tuple[int, int], widths: list[int], repeats: int) -> list[dict]:
    """One planning step (3 members + gradient) for each execution path, same weights and input."""
    w, h = resolution
    members = []
    for k in range(3):
        torch.manual_seed(k)
        members.append(DepthUNet(widths, init_log_depth=-3.0 + 0.1 * k))
    cfg = {"resolution": [w, h], "depth_encoding": DEPTH_ENCODING}
    rng = np.random.default_rng(0)
    rgb = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    pts = np.stack([rng.uniform(0, w - 1, 25), rng.uniform(0, h - 1, 25), rng.uniform(0.01, 0.1, 25)], 1)
    rows, ref = [], None
    for precision in ("fp32", "bf16"):
        for mode in ("loop", "grouped", "vmap"):
            ens = Ensemble(members, cfg, precision=precision, batched=mode)
            t = _timeit(lambda: ens.predict(rgb, pts), repeats)
            p = ens.predict(rgb, pts)
            if ref is None:
                ref = p
            corr = float(np.corrcoef(ref.gradient.ravel(), p.gradient.ravel())[0, 1])
            rows.append({"resolution": [w, h], "widths": list(widths), "precision": precision, "mode": mode,
                         "ms": t["min_s"] * 1e3, "ms_median": t["median_s"] * 1e3,
                         "depth_max_rel_diff": float(np.max(np.abs(p.depth / ref.depth - 1))),
                         "gradient_corr": corr,
                         "shipped": precision == resolve_precision(DEFAULT_PRECISION) and mode == _shipped_mode()})
    return rows


def _shipped_mode() -> str:
    return {True: "grouped", False: "loop"}.get(DEFAULT_BATCHED, DEFAULT_BATCHED)  # type: ignore[arg-type]


def accuracy(data_dir: str, weights: str, limit: int | None) -> dict:
    """Val-split metrics of the ensemble mean in fp32 and bf16 (0 and 25 random touches)."""
    from probemde_core.data.dataset import load_split
    from probemde_core.metrics import depth_metrics
    from probemde_core.model.sparse import random_indices

    out = {}
    for precision in ("fp32", "bf16"):
        ens = Ensemble.load(weights, precision=precision)
        arr = load_split(data_dir, "val", ens.resolution, limit=limit)
        res = {}
        for n in (0, 25):
            rows, grads = [], []
            for i in range(len(arr)):
                flat = random_indices(arr.depth[i], n, np.random.default_rng([0, i, n]))
                v, u = np.divmod(flat, arr.depth.shape[2])
                p = ens.predict(arr.rgb[i], np.stack([u, v, arr.depth[i].reshape(-1)[flat]], 1))
                rows.append(depth_metrics(p.depth, arr.depth[i]))
                grads.append(p.gradient)
            res[str(n)] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            res[str(n)]["_gradients"] = np.stack(grads)
        out[precision] = res
    summary = {"frames": len(arr), "fp32": {}, "bf16": {}, "rel_diff": {}, "gradient_corr": {}}
    for n in ("0", "25"):
        g32, g16 = out["fp32"][n].pop("_gradients"), out["bf16"][n].pop("_gradients")
        summary["fp32"][n], summary["bf16"][n] = out["fp32"][n], out["bf16"][n]
        summary["rel_diff"][n] = {k: abs(out["bf16"][n][k] / out["fp32"][n][k] - 1) for k in out["fp32"][n]}
        summary["gradient_corr"][n] = float(np.mean([np.corrcoef(a.ravel(), b.ravel())[0, 1]
                                                     for a, b in zip(g32, g16)]))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.ensemble", description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=10, help="timed repeats per latency figure (min is reported)")
    ap.add_argument("--steps", type=int, default=5, help="timed training steps per throughput figure")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--skip-paper", action="store_true", help="skip the 512x512 figures")
    ap.add_argument("--accuracy", metavar="DATA_DIR", default=None, help="dataset for the fp32-vs-bf16 metric check")
    ap.add_argument("--weights", metavar="DIR", default=None, help="trained ensemble for --accuracy")
    ap.add_argument("--limit", type=int, default=None, help="val frames for --accuracy (default: all)")
    ap.add_argument("--json", metavar="PATH", default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cmd = "python -m bench.ensemble " + " ".join(argv if argv is not None else sys.argv[1:])
    report: dict = {"command": cmd.strip(), "torch": torch.__version__, "threads": torch.get_num_threads(),
                    "training": [], "latency": []}
    print(f"# MDE ensemble benchmark (torch {torch.__version__}, {torch.get_num_threads()} threads)")
    print("\n## Training throughput (synthetic batch, Adam step, min over steps)")
    profiles = [("cpu", "bf16"), ("cpu", "fp32")] + ([] if args.skip_paper else [("paper", "fp32"), ("paper", "bf16")])
    for prof, prec in profiles:
        r = training_throughput(prof, prec, args.steps, batch=2 if prof == "paper" else None)
        report["training"].append(r)
        print(f"{prof:6s} {r['resolution'][0]}x{r['resolution'][1]} widths {r['widths']} batch {r['batch']} {prec}: "
              f"{r['samples_per_s']:.1f} samples/s (median {r['samples_per_s_median']:.1f}); "
              f"{r['parameters']} parameters")
    print("\n## One planning step: 3 members forward + dU_total/dS (min over repeats)")
    cpu = settings_from_profile("cpu")
    sizes = [(cpu.resolution, cpu.widths)] + ([] if args.skip_paper else [((512, 512), [64, 128, 256])])
    for res, widths in sizes:
        rows = planning_latency(res, widths, args.repeats if res[0] < 256 else max(2, args.repeats // 3))
        report["latency"].extend(rows)
        base = rows[0]["ms"]
        for r in rows:
            print(f"{res[0]}x{res[1]} widths {widths} {r['precision']} {r['mode']:7s}: {r['ms']:8.1f} ms "
                  f"(median {r['ms_median']:.1f}, {base / r['ms']:.2f}x vs fp32 loop; depth diff "
                  f"{r['depth_max_rel_diff']:.1e}, gradient corr {r['gradient_corr']:.5f})"
                  f"{'  <- shipped' if r['shipped'] else ''}")
    if args.accuracy:
        if not args.weights:
            ap.error("--accuracy needs --weights")
        acc = accuracy(args.accuracy, args.weights, args.limit)
        report["accuracy"] = acc
        print(f"\n## bf16 vs fp32 on {acc['frames']} val frames ({args.weights})")
        for n in ("0", "25"):
            worst = max(acc["rel_diff"][n].items(), key=lambda kv: kv[1])
            print(f"{n:>2} touches: AbsRel fp32 {acc['fp32'][n]['abs_rel']:.4f} bf16 {acc['bf16'][n]['abs_rel']:.4f}; "
                  f"largest metric change {worst[0]} {worst[1] * 100:.2f} %; "
                  f"gradient corr {acc['gradient_corr'][n]:.4f}")
    print(f"\nreproduce: {report['command']}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
