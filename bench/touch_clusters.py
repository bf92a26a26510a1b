"""Why clustered exact touches make the prediction run away, on validation scenes only.

Part 1, dense clusters: per scene, N exact touches (ground truth) on distinct valid pixels within a disc of radius r
around a centre (the pixel of highest zero-touch variance, where greedy variance goes first, and a random valid
pixel), for every N and r. Prints, per (N, r), AbsRel and RMSE against no touches (mean, 95 % CI, paired t-test), the
mean |error| and std change per ring of distance from the centre, and the touched depths' relative spread.

Part 2, what sets of touches look like: the greedy planners' 25 exact touches (as `probemde benchmark` runs them)
and the training sampler's sets (the profile's density) measured alike: distinct pixels, radius of gyration, the
share within 5 px of their median pixel, and each set's largest number of touches within 5 px of one touch.

    python -m bench.touch_clusters [--seeds 100000:100020] [--weights standard] [--without-correction]
        [--points 1,5,10,25,50] [--radius-px 2,5,10] [--json runs/touch_clusters/standard.json]
        [--figure docs/figures/touch_clusters.png]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

from probemde_core.evaluation import benchmark as bm
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.metrics import depth_metrics
from probemde_core.model.sparse import disc_indices, draw_training_indices
from probemde_core.evaluation.stats import json_clean, mean_ci95
from probemde_core.training.profile import load_profile
from probemde_core.sensing.ground_truth import GroundTruthSensor

#: edges of the rings of distance from the cluster's centre [px at the ensemble's resolution]
RING_EDGES_PX = (0.0, 5.0, 15.0, 30.0, 60.0, np.inf)
RING_NAMES = ("0-5", "5-15", "15-30", "30-60", ">60")


def disc_touches(depth_m: np.ndarray, centre_uv: tuple[int, int], n: int, radius_px: float,
                 rng: np.random.Generator) -> np.ndarray:
    """(m, 3) exact touches (u, v, depth_m) on m = min(n, available) distinct valid pixels within ``radius_px``."""
    flat = disc_indices(depth_m, centre_uv, n, radius_px, rng)
    w = depth_m.shape[1]
    return np.column_stack([flat % w, flat // w, depth_m.reshape(-1)[flat]]).astype(np.float64)


def ring_means(values: np.ndarray, distance_px: np.ndarray, valid: np.ndarray) -> list[float]:
    """Mean of ``values`` over valid pixels in each ring of distance (NaN where a ring is empty)."""
    out = []
    for lo, hi in zip(RING_EDGES_PX[:-1], RING_EDGES_PX[1:]):
        ring = valid & (distance_px >= lo) & (distance_px < hi)
        out.append(float(values[ring].mean()) if ring.any() else float("nan"))
    return out


def set_shape(uv: np.ndarray) -> dict:
    """Distinct pixels, radius of gyration [px], share within 5 px of the median pixel, most touches within 5 px
    of one touch, for one set of touched pixels (n, 2)."""
    px = np.unique(np.rint(uv).astype(int), axis=0)
    if len(px) == 0:
        return {"n": 0, "distinct": 0, "gyration_px": float("nan"), "within5_share": float("nan"), "max_within5": 0}
    centre = np.median(px, axis=0)
    d = np.hypot(*(px - centre).T)
    pair = np.hypot(*(px[:, None, :] - px[None, :, :]).transpose(2, 0, 1))
    return {"n": int(len(uv)), "distinct": int(len(px)),
            "gyration_px": float(np.sqrt(((px - px.mean(axis=0)) ** 2).sum(axis=1).mean())),
            "within5_share": float((d <= 5).mean()), "max_within5": int((pair <= 5).sum(axis=1).max())}


def cluster_rows(ensemble: Ensemble, seeds: list[int], points: list[int], radii: list[float]) -> list[dict]:
    """Part 1: one row per scene, centre kind, N and r."""
    w, h = ensemble.resolution
    world = GroundTruthSensor()
    rows = []
    for seed in seeds:
        frame = world.render(seed, w, h)
        rgb, gt = np.asarray(frame.rgb), np.asarray(frame.depth, dtype=np.float64)
        valid = np.isfinite(gt) & (gt > 0)
        first = ensemble.predict(rgb, np.zeros((0, 3)), gradient=False)
        rng = np.random.default_rng(seed)
        var0 = np.where(valid, first.variance, -np.inf)
        centres = {"max_variance": np.unravel_index(int(np.argmax(var0)), gt.shape)[::-1]}
        flat = np.flatnonzero(valid)
        r = int(rng.choice(flat))
        centres["random"] = (r % w, r // w)
        m0 = depth_metrics(first.depth, gt)
        cases = [(kind, n, radius, disc_touches(gt, c, n, radius, rng))
                 for kind, c in centres.items() for n in points for radius in radii]
        preds = ensemble.predict_batch([rgb] * len(cases), [c[3] for c in cases], gradient=False)
        vv, uu = np.mgrid[0:h, 0:w]
        err0, std0 = np.abs(first.depth - gt), np.sqrt(first.variance)
        for (kind, n, radius, touches), pred in zip(cases, preds):
            c = centres[kind]
            dist = np.hypot(uu - c[0], vv - c[1])
            m = depth_metrics(pred.depth, gt)
            depths = touches[:, 2]
            rows.append({"seed": seed, "centre": kind, "points": n, "radius_px": radius, "distinct": len(touches),
                         "abs_rel_0": m0["abs_rel"], "abs_rel": m["abs_rel"], "rmse_0_m": m0["rmse"], "rmse_m": m["rmse"],
                         "error_change_m": ring_means(np.abs(pred.depth - gt) - err0, dist, valid),
                         "std_change_m": ring_means(np.sqrt(pred.variance) - std0, dist, valid),
                         "u_ratio": float(pred.u_total / first.u_total),
                         "touch_spread": float(depths.std() / depths.mean()) if len(depths) else 0.0,
                         "max_rise_m": float(np.max(np.where(valid, pred.depth - first.depth, -np.inf)))})
        print(f"scene {seed}: done ({len(cases)} cases)", flush=True)
    return rows


def planner_shapes(ensemble: Ensemble, seeds: list[int], strategies: list[str]) -> dict[str, list[dict]]:
    """Part 2a: the shape of each planner's 25 exact touches, as the benchmark chooses them."""
    out: dict[str, list[dict]] = {s: [] for s in strategies}
    for seed in seeds:
        planners = {s: bm.make_planner(s) for s in strategies}
        scene = bm.run_scene(ensemble, seed, planners, 5, 5, keep_arrays=True)
        for s in strategies:
            out[s].append(set_shape(np.asarray(scene.runs[s].sparse_points)[:, :2]))
    return out


def training_shapes(ensemble: Ensemble, seeds: list[int], profile: str, dense: float | None = None,
                    sets_per_image: int = 10) -> list[dict]:
    """Part 2b: the shape of the training sampler's non-empty sets on the same scenes' depth maps (``dense``: the
    share of dense-cluster sets, default the profile's)."""
    density = dict(load_profile(profile)["training"]["sparse_density"])
    if dense is not None:
        density["dense_cluster_probability"] = dense
    w, h = ensemble.resolution
    world, rng, out = GroundTruthSensor(), np.random.default_rng(0), []
    for seed in seeds:
        gt = np.asarray(world.render(seed, w, h).depth, dtype=np.float64)
        for j, flat in enumerate(draw_training_indices(gt, sets_per_image, rng, density)):
            if len(flat):
                out.append(set_shape(np.column_stack([flat % w, flat // w])))
    return out


def _mean_ci(values: np.ndarray) -> dict:
    mean, half = mean_ci95(values)
    return {"mean": mean, "ci95": half if half is not None else float("nan")}


def summarise(rows: list[dict]) -> list[dict]:
    """Per (N, r) over scenes and centres: AbsRel and RMSE with 95 % CI, paired t-test against no touches."""
    table = []
    for key in sorted({(r["points"], r["radius_px"]) for r in rows}):
        sel = [r for r in rows if (r["points"], r["radius_px"]) == key]
        a0, a = np.array([r["abs_rel_0"] for r in sel]), np.array([r["abs_rel"] for r in sel])
        e0, e = np.array([r["rmse_0_m"] for r in sel]), np.array([r["rmse_m"] for r in sel])
        table.append({"points": key[0], "radius_px": key[1], "n": len(sel),
                      "abs_rel_0": _mean_ci(a0), "abs_rel": _mean_ci(a), "abs_rel_p": float(stats.ttest_rel(a, a0).pvalue),
                      "rmse_0_m": _mean_ci(e0), "rmse_m": _mean_ci(e), "rmse_p": float(stats.ttest_rel(e, e0).pvalue),
                      "worse_share": float(np.mean(e > e0)),
                      "error_change_m": np.nanmean([r["error_change_m"] for r in sel], axis=0).tolist(),
                      "std_change_m": np.nanmean([r["std_change_m"] for r in sel], axis=0).tolist(),
                      "u_ratio": float(np.mean([r["u_ratio"] for r in sel])),
                      "max_rise_mm": float(np.median([r["max_rise_m"] for r in sel]) * 1e3),
                      "spread_rmse_spearman": float(stats.spearmanr([r["touch_spread"] for r in sel],
                                                                    e - e0).statistic) if len(sel) > 2 else None})
    return table


def print_tables(table: list[dict], shapes: dict[str, list[dict]]) -> None:
    print("\nDense clusters of exact touches (mean over scenes and centres; 95 % CI; paired t-test vs 0 touches)")
    print(f"{'N':>3} {'r px':>5} {'AbsRel 0 -> N':>22} {'p':>7} {'RMSE mm 0 -> N':>24} {'p':>7} {'worse':>6} "
          f"{'U ratio':>7} {'rise mm':>7} {'rho':>5}  |err| change per ring mm ({', '.join(RING_NAMES)})")
    for t in table:
        a0, a, e0, e = t["abs_rel_0"], t["abs_rel"], t["rmse_0_m"], t["rmse_m"]
        rings = " ".join(f"{x * 1e3:+.2f}" for x in t["error_change_m"])
        print(f"{t['points']:>3} {t['radius_px']:>5g} {a0['mean']:.3f} -> {a['mean']:.3f} ±{a['ci95']:.3f} "
              f"{t['abs_rel_p']:>7.1e} {e0['mean'] * 1e3:6.2f} -> {e['mean'] * 1e3:6.2f} ±{e['ci95'] * 1e3:5.2f} "
              f"{t['rmse_p']:>7.1e} {t['worse_share']:>6.0%} {t['u_ratio']:>7.2f} {t['max_rise_mm']:>7.1f} "
              f"{t['spread_rmse_spearman'] if t['spread_rmse_spearman'] is not None else float('nan'):>5.2f}  {rings}")
    print("rho: Spearman of the touched depths' relative spread with the RMSE change over scenes and centres; "
          "rise: median of the largest depth rise over the zero-touch prediction")
    print("\nShapes of touch sets (median over sets; the last column: the share of sets with 10 or more touches "
          "within 5 px of one)")
    print(f"{'source':>24} {'sets':>5} {'touches':>7} {'distinct':>8} {'gyration px':>11} {'within 5 px':>11} "
          f"{'max in 5 px':>11} {'sets >= 10 in 5 px':>18}")
    for name, rows in shapes.items():
        med = {k: float(np.median([r[k] for r in rows])) for k in ("n", "distinct", "gyration_px", "within5_share",
                                                                     "max_within5")}
        print(f"{name:>24} {len(rows):>5} {med['n']:>7.0f} {med['distinct']:>8.0f} {med['gyration_px']:>11.1f} "
              f"{med['within5_share']:>11.0%} {med['max_within5']:>11.0f} "
              f"{np.mean([r['max_within5'] >= 10 for r in rows]):>18.0%}")


def figure(table: list[dict], path: str) -> None:
    """RMSE change against N per radius, and the |error| change per ring of distance for the middle radius."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for radius in sorted({t["radius_px"] for t in table}):
        sel = [t for t in table if t["radius_px"] == radius]
        a.errorbar([t["points"] for t in sel], [(t["rmse_m"]["mean"] - t["rmse_0_m"]["mean"]) * 1e3 for t in sel],
                   yerr=[t["rmse_m"]["ci95"] * 1e3 for t in sel], marker="o", capsize=3, label=f"disc r = {radius:g} px")
    a.axhline(0, color="k", lw=0.8)
    a.set_xscale("log")
    a.set_yscale("symlog", linthresh=1)
    a.set_xlabel("exact touches in the disc (N)")
    a.set_ylabel("RMSE change vs no touches [mm]")
    a.legend()
    a.set_title("Touches clustered in a disc (mean, 95 % CI)")
    centres = np.array([2.5, 10, 22.5, 45, 75])
    radius = sorted({t["radius_px"] for t in table})[len({t["radius_px"] for t in table}) // 2]
    for t in (t for t in table if t["radius_px"] == radius):
        b.plot(centres, np.array(t["error_change_m"]) * 1e3, marker="o", label=f"N = {t['points']}")
    b.axhline(0, color="k", lw=0.8)
    b.set_yscale("symlog", linthresh=1)
    b.set_xticks(centres, RING_NAMES)
    b.set_xlabel("distance from the cluster's centre [px]")
    b.set_ylabel("mean |error| change [mm]")
    b.set_title(f"Where the error grows (disc r = {radius:g} px)")
    b.legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def compare_figure(runs: dict[str, list[dict]], path: str, radius_px: float = 5.0) -> None:
    """RMSE change against N in a disc of ``radius_px`` for several ensembles' tables (label -> table)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, table in runs.items():
        sel = [t for t in table if t["radius_px"] == radius_px]
        ax.errorbar([t["points"] for t in sel], [(t["rmse_m"]["mean"] - t["rmse_0_m"]["mean"]) * 1e3 for t in sel],
                    yerr=[t["rmse_m"]["ci95"] * 1e3 for t in sel], marker="o", capsize=3, label=label)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=1)
    ax.set_xlabel(f"exact touches within {radius_px:g} px (N)")
    ax.set_ylabel("RMSE change vs no touches [mm]")
    ax.set_title("Dense clusters, before and after the fine-tune")
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100000:100020", help="validation scene seeds lo:hi (default 100000:100020)")
    ap.add_argument("--weights", default="standard", help="ensemble (a shipped name or a directory)")
    ap.add_argument("--without-correction", action="store_true",
                    help="the ensemble without its index's touch correction (model.touch_correction)")
    ap.add_argument("--profile", default="standard", help="profile whose training sampler part 2 measures")
    ap.add_argument("--points", default="1,5,10,25,50", help="touches per disc, comma-separated")
    ap.add_argument("--radius-px", default="2,5,10", help="disc radii [px], comma-separated")
    ap.add_argument("--training-dense", type=float, default=0.35,
                    help="also measure the training sets with this share of dense clusters (default 0.35; 0: not)")
    ap.add_argument("--planner-seeds", type=int, default=5, help="scenes (the first of --seeds) for part 2")
    ap.add_argument("--json", help="write rows and tables here")
    ap.add_argument("--plot-runs", nargs="+", metavar="JSON",
                    help="only draw --figure comparing these earlier --json runs (labelled by their 'label', else their --weights)")
    ap.add_argument("--figure", help="write the figure here (PNG)")
    a = ap.parse_args(argv)
    if a.plot_runs:
        if not a.figure:
            ap.error("--plot-runs needs --figure")
        try:
            docs = [json.loads(Path(p).read_text()) for p in a.plot_runs]
        except (OSError, ValueError) as exc:
            ap.error(f"cannot read the runs: {exc}")
        compare_figure({d.get("label", d["weights"]): d["table"] for d in docs}, a.figure)
        return 0
    try:
        lo, hi = (int(x) for x in a.seeds.split(":"))
        seeds = list(range(lo, hi))
        bm.check_seeds(seeds, "val")
        ensemble = Ensemble.load(a.weights, touch_correction=False if a.without_correction else None)
        points = [int(x) for x in a.points.split(",")]
        radii = [float(x) for x in a.radius_px.split(",")]
    except (ValueError, ProbeMDEError) as exc:
        ap.error(str(exc))
    rows = cluster_rows(ensemble, seeds, points, radii)
    table = summarise(rows)
    shapes = planner_shapes(ensemble, seeds[:a.planner_seeds], ["greedy_variance", "greedy_gradient", "random"])
    shapes[f"training, {a.profile}"] = training_shapes(ensemble, seeds[:a.planner_seeds], a.profile, 0.0)
    if a.training_dense:
        shapes[f"training, dense {a.training_dense:g}"] = training_shapes(ensemble, seeds[:a.planner_seeds], a.profile,
                                                                          a.training_dense)
    print_tables(table, shapes)
    if a.figure:
        figure(table, a.figure)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(json_clean({"weights": a.weights, "touch_correction":
                                                       ensemble.touch_correction, "seeds": a.seeds, "rows": rows,
                                                       "table": table, "shapes": shapes}), indent=1))
    print(f"\nreproduce: python -m bench.touch_clusters --seeds {a.seeds} --weights {a.weights} --points {a.points} "
          f"--radius-px {a.radius_px}{' --without-correction' if a.without_correction else ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
