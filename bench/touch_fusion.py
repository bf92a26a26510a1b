"""Is it the arm's touch errors or the ensemble's fusion of touches that limits what arm probes buy? On validation
scenes only: each strategy's arm run as `probemde benchmark --probe arm` runs it (the shipped arm-touch ensemble,
both arms), then one more prediction from the same contact pixels with their true depth (an ideal reading where
the arm touched). Prints AbsRel at 0 probes, after the arm's touches and after the ideal ones (mean, 95 % CI,
paired t-test), the touch error (measured - true depth) and the 0-probe prediction's error at the touched pixels,
and how each scene's gain goes with that 0-probe error (Spearman).

    python -m bench.touch_fusion [--seeds 100000:100024] [--strategies random,spaced_random] [--retries 0]
"""
from __future__ import annotations

import argparse
import json

import numpy as np
from scipy import stats

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.arm_config import arm_selection, load_arm_configs
from probemde_core.sensing.arm_sensor import ArmWorld
from probemde_core.model.ensemble import Ensemble, arm_touch_weights
from probemde_core.errors import ProbeMDEError
from probemde_core.metrics import depth_metrics
from probemde_core.planning.planners import with_arm_touch_options
from probemde_core.evaluation.stats import json_clean, mean_ci95


def scene_row(ensemble: Ensemble, seed: int, strategy: str, retries: int) -> dict:
    """One strategy's arm run on one scene, and the prediction from its contact pixels at their true depth."""
    options = with_arm_touch_options({}, [strategy]).get(strategy, {})
    world = ArmWorld(load_arm_configs(arm_selection("both")), seed=0)
    scene = bm.run_scene(ensemble, seed, {strategy: bm.make_planner(strategy, **options)}, 5, 5, world=world,
                         keep_arrays=True, retries=retries)
    run, gt = scene.runs[strategy], scene.depth_gt.astype(np.float64)
    points = np.asarray(run.sparse_points, dtype=np.float64)
    h, w = gt.shape
    u = np.clip(np.rint(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(points[:, 1]).astype(int), 0, h - 1)
    ideal = points.copy()
    ideal[:, 2] = gt[v, u]
    at_ideal = ensemble.predict(scene.rgb, ideal, gradient=False)
    first = run.predictions[0].depth
    return {"seed": seed, "contacts": len(points), "abs_rel_0": run.metrics[0]["abs_rel"],
            "abs_rel_arm": run.metrics[-1]["abs_rel"], "abs_rel_ideal": depth_metrics(at_ideal.depth, gt)["abs_rel"],
            "touch_error_mm": (1e3 * (points[:, 2] - gt[v, u])).tolist(),
            "first_error_mm": (1e3 * (first[v, u] - gt[v, u])).tolist()}


def summary(rows: list[dict]) -> dict:
    a0, arm, ideal = (np.array([r[k] for r in rows]) for k in ("abs_rel_0", "abs_rel_arm", "abs_rel_ideal"))
    touch = np.concatenate([r["touch_error_mm"] for r in rows])
    bias = np.array([np.mean(r["first_error_mm"]) if r["first_error_mm"] else np.nan for r in rows])
    gain = arm / a0 - 1
    ok = np.isfinite(bias)
    return {"scenes": len(rows), "abs_rel_0": mean_ci95(a0), "abs_rel_arm": mean_ci95(arm),
            "abs_rel_ideal": mean_ci95(ideal), "arm_minus_ideal": mean_ci95(arm - ideal),
            "p_arm_vs_ideal": float(stats.ttest_rel(arm, ideal).pvalue), "worse_than_0": int((arm > a0).sum()),
            "ideal_worse_than_0": int((ideal > a0).sum()), "contacts": float(np.mean([r["contacts"] for r in rows])),
            "touch_error_mm": {"mean": float(touch.mean()), "sd": float(touch.std()),
                               "p95_abs": float(np.percentile(np.abs(touch), 95))},
            "first_bias_mm_abs": mean_ci95(np.abs(bias[ok])),
            "spearman_gain_vs_abs_first_bias": float(stats.spearmanr(gain[ok], np.abs(bias[ok])).statistic),
            "median_abs_first_bias_mm": float(np.median(np.abs(bias[ok]))),
            "gain_small_bias_half": float(gain[ok][np.abs(bias[ok]) < np.median(np.abs(bias[ok]))].mean()),
            "gain_large_bias_half": float(gain[ok][np.abs(bias[ok]) >= np.median(np.abs(bias[ok]))].mean()),
            "worse_seeds_arm": [r["seed"] for r in rows if r["abs_rel_arm"] > r["abs_rel_0"]],
            "worse_seeds_ideal": [r["seed"] for r in rows if r["abs_rel_ideal"] > r["abs_rel_0"]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="100000:100024", help="validation seed range A:B (default 100000:100024)")
    ap.add_argument("--strategies", default="random,spaced_random",
                    help="comma-separated (default random,spaced_random)")
    ap.add_argument("--retries", type=int, default=0, help="re-plans per iteration (default 0, the session's)")
    ap.add_argument("--json", help="write the per-scene rows and the summary here")
    args = ap.parse_args(argv)
    if args.retries < 0:
        ap.error(f"--retries must be >= 0, got {args.retries}")
    try:
        lo, hi = (int(x) for x in args.seeds.split(":"))
        seeds = range(lo, hi)
        bm.check_seeds(seeds, "val")
        strategies = bm.resolve_strategies(args.strategies.split(","))
    except ValueError:
        ap.error(f"--seeds expects A:B, got '{args.seeds}'")
    except ProbeMDEError as exc:
        ap.error(str(exc))
    ensemble = Ensemble.load(arm_touch_weights())
    out = {}
    for strategy in strategies:
        rows = []
        for seed in seeds:
            rows.append(scene_row(ensemble, seed, strategy, args.retries))
            r = rows[-1]
            print(f"  {strategy} scene {seed}: AbsRel {r['abs_rel_0']:.4f} -> arm {r['abs_rel_arm']:.4f}, "
                  f"ideal at the same pixels {r['abs_rel_ideal']:.4f}", flush=True)
        out[strategy] = {"summary": summary(rows), "scenes": rows}
    print(f"\n{len(seeds)} validation scenes {seeds.start}-{seeds.stop - 1}, ensemble {arm_touch_weights()}, "
          f"both arms, 5 x 5 targets, {args.retries} re-plans; AbsRel mean (95 % CI)")
    print("| strategy | contacts | 0 probes | arm touches | true depth at the same pixels | arm - ideal (p) | "
          "worse than 0 probes (arm / ideal) | touch error mm mean, sd | |mean 0-probe error| there mm | "
          "Spearman(gain, that error) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    def ci(m: tuple[float, float | None]) -> str:
        return f"{m[0]:.4f}" + ("" if m[1] is None else f" (±{m[1]:.4f})")

    for strategy, res in out.items():
        s = res["summary"]
        print(f"| {strategy} | {s['contacts']:.1f} | {ci(s['abs_rel_0'])} | {ci(s['abs_rel_arm'])} | "
              f"{ci(s['abs_rel_ideal'])} | {s['arm_minus_ideal'][0]:+.4f} ({s['p_arm_vs_ideal']:.2g}) | "
              f"{s['worse_than_0']} / {s['ideal_worse_than_0']} of {s['scenes']} | "
              f"{s['touch_error_mm']['mean']:+.2f}, {s['touch_error_mm']['sd']:.2f} | "
              f"{s['first_bias_mm_abs'][0]:.2f} | {s['spearman_gain_vs_abs_first_bias']:+.2f} |")
    for strategy, res in out.items():
        s = res["summary"]
        print(f"{strategy}: AbsRel change in the half of the scenes whose |mean 0-probe error| at the touched pixels "
              f"is below its median ({s['median_abs_first_bias_mm']:.2f} mm) {100 * s['gain_small_bias_half']:+.1f} %,"
              f" in the other half {100 * s['gain_large_bias_half']:+.1f} %; worse than 0 probes: arm "
              f"{s['worse_seeds_arm']}, true depth {s['worse_seeds_ideal']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(json_clean(out), fh, indent=1)
    print(f"reproduce: python -m bench.touch_fusion --seeds {args.seeds} --strategies {args.strategies} "
          f"--retries {args.retries}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
