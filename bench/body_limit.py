"""Does the tube body hold its limit with predicted maps? The arm benchmark per body-check rule, chunk by chunk.

``run`` benchmarks the seeds A:B (validation unless ``--split test``) with the simulated arms touching (both arms,
the arm-touch ensemble, the session's planner, the benchmark's arm defaults) once per rule: each
``--k`` is safety.body_margin_std (the surface the controller checks its nominal tubes against moved that many
predicted standard deviations nearer: arm/body.py ``checked_depth_m``), with ``--margin-m`` as safety.body_margin_m
(defaults: config/arm.yaml's). Each chunk's benchmark JSON (with every attempt's real tube-body press,
``per_scene.<strategy>.body_press_m``) goes to OUT/<rule>/chunk_A_B.json; a chunk whose JSON exists is skipped, so
a stopped sweep goes on where it stopped. ``report`` prints per rule: attempts, the deepest real press of the tube
surface into tissue, the attempts past safety.max_body_penetration_m, and what the rule costs: contacts per
attempt, body and tip safety stops, attempts and contacts per scene, AbsRel after the budget.

    python -m bench.body_limit run --seeds 100000:100030 --k 0,1,2 --out runs/body_limit --jobs 2
    python -m bench.body_limit run --split test --seeds 201360:201390 --out runs/body_limit_test --jobs 2   # as shipped
    python -m bench.body_limit report runs/body_limit [MORE_FOLDERS ...] [--baseline k0]
    python -m bench.body_limit explain --seeds 100037:100038 --k 0 [--unseen-tissue wall]
    python -m bench.body_limit reach --seeds 100000:100020 [--scene-kind mesh:PATH] [--resolution 64] [--margin-m M,..]

``explain`` reruns scenes as ``run`` does (one thread, as in a ``--jobs`` worker, so the rows are the sweep's) and
prints one JSON line per attempt past the limit: where the real tube surface pressed deepest (the body point, in view
or not, its pixel), what the controller's map showed there (its depth and std against the true depth), and the angle
between the target's ray and the predicted surface (90: head-on); where a first probe felt tissue on the standoff
approach, those figures are the second probe's and ``attempt_press_mm`` (the attempt's press) is deeper. ``reach``
prints the share of each view's true depth that the arms reach with each model of the tissue outside the view
(safety.unseen_tissue) and each ``--margin-m``, and the views where they reach nothing.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from probemde_core.evaluation.stats import mean_ci95

#: the session's planner (`probemde session` / `make demo`) and the re-plans that give ~37 attempts a scene
STRATEGY = "probemde"
RETRIES = 2


def rule_name(k: float | None, margin_m: float | None, free_radius_m: float | None = None,
              unseen_m: float | None = None, unseen_tissue: str | None = None) -> str:
    """The folder of one rule: 'config' for config/arm.yaml's safety as it is, else k<K> and, where they are not
    the config's, m<margin>, f<free radius> and u<unseen clearance> (micrometres) and the unseen-tissue model."""
    if k is None and margin_m is None and free_radius_m is None and unseen_m is None and unseen_tissue is None:
        return "config"
    return (("k-config" if k is None else f"k{k:g}") + ("" if margin_m is None else f"_m{margin_m * 1e6:.0f}um")
            + ("" if free_radius_m is None else f"_f{free_radius_m * 1e6:.0f}um")
            + ("" if unseen_m is None else f"_u{unseen_m * 1e6:.0f}um")
            + ("" if unseen_tissue is None else f"_{unseen_tissue}"))


def rule_configs(k: float | None, margin_m: float | None, free_radius_m: float | None = None,
                 unseen_m: float | None = None, unseen_tissue: str | None = None) -> tuple:
    """Both arms' configs with safety.body_margin_std = k, safety.body_margin_m = margin_m,
    safety.free_radius_m = free_radius_m, safety.unseen_clearance_m = unseen_m and safety.unseen_tissue =
    unseen_tissue where given (None: config/arm.yaml's)."""
    from probemde_core.arm.arm_config import load_arm_configs

    over: dict = {}
    if k is not None:
        over["safety.body_margin_std"] = float(k)
    if margin_m is not None:
        over["safety.body_margin_m"] = float(margin_m)
    if free_radius_m is not None:
        over["safety.free_radius_m"] = float(free_radius_m)
    if unseen_m is not None:
        over["safety.unseen_clearance_m"] = float(unseen_m)
    if unseen_tissue is not None:
        over["safety.unseen_tissue"] = unseen_tissue
    return tuple(c.replace(**over) if over else c for c in load_arm_configs())


def run_chunk(ensemble, seeds: list[int], split: str, cfgs: tuple, strategy: str, retries: int, jobs: int) -> dict:
    """One chunk's benchmark JSON under one rule (the arms' ``cfgs``), the rule and the limit in its config."""
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.sensing.arm_sensor import ArmSensor
    from probemde_core.planning import with_arm_touch_options

    result = bm.run_benchmark(ensemble, seeds, strategies=[strategy], split=split, world=ArmSensor(cfgs, seed=0),
                              planner_config=with_arm_touch_options({}, [strategy]), retries=retries, jobs=jobs,
                              extra_config={"probe": "arm", "body_margin_std": cfgs[0].safety.body_margin_std,
                                            "body_margin_m": cfgs[0].safety.body_margin_m,
                                            "free_radius_m": cfgs[0].safety.free_radius_m,
                                            "unseen_clearance_m": cfgs[0].safety.unseen_clearance_m,
                                            "unseen_tissue": cfgs[0].safety.unseen_tissue,
                                            "max_body_penetration_m": min(c.safety.max_body_penetration_m
                                                                          for c in cfgs)})
    return result.to_json()


def run(args: argparse.Namespace) -> int:
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.model.ensemble import Ensemble, arm_touch_weights
    from probemde_core.io_utils import write_json

    lo, hi = args.seeds
    bm.check_seeds(range(lo, hi), args.split)
    ensemble = Ensemble.load(args.weights or arm_touch_weights())
    for k in args.k:
        folder = args.out / rule_name(k, args.margin_m, args.free_radius_m, args.unseen_m, args.unseen_tissue)
        folder.mkdir(parents=True, exist_ok=True)
        for a in range(lo, hi, args.chunk):
            b = min(a + args.chunk, hi)
            path = folder / f"chunk_{a}_{b}.json"
            if path.exists():
                continue
            cfgs = rule_configs(k, args.margin_m, args.free_radius_m, args.unseen_m, args.unseen_tissue)
            doc = run_chunk(ensemble, list(range(a, b)), args.split, cfgs, args.strategy, args.retries, args.jobs)
            write_json(path, doc)
            press = doc["body_press"][args.strategy]
            print(f"{folder.name} {a}:{b}: {press['attempts']} attempts, deepest body press "
                  f"{press['max_m'] * 1e3:.3f} mm", flush=True)
    return 0


def incidence_deg(camera, depth_m: np.ndarray) -> np.ndarray:
    """Angle (H, W, degrees; 90 head-on, 0 grazing) between each pixel's ray and the surface a depth map shows
    there (its normal from the back-projected neighbours); NaN where the map has no surface."""
    depth = np.asarray(depth_m, dtype=np.float64)
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    points = camera.back_project(uv, depth.ravel()).reshape(camera.height, camera.width, 3)
    normal = np.cross(np.gradient(points, axis=1), np.gradient(points, axis=0))
    norm = np.linalg.norm(normal, axis=2)
    rays = camera.rays(uv).reshape(camera.height, camera.width, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.einsum("hwc,hwc->hw", normal, rays)) / norm
    return np.degrees(np.arcsin(np.clip(cos, 0.0, 1.0)))


def _map_pixel(camera, map_shape: tuple, uv) -> tuple[int, int]:
    """(row, col) of a map of ``map_shape`` (H, W; any resolution of the view) nearest pixel ``uv`` of ``camera``."""
    from probemde_core.camera import nearest_pixel, rescale_uv

    h, w = map_shape[:2]
    rows, cols = nearest_pixel(rescale_uv(np.asarray(uv, dtype=np.float64), (camera.width, camera.height), (w, h)),
                               w, h)
    return int(rows[0]), int(cols[0])


def _incidence_at(camera, depth_m: np.ndarray, pixel) -> float:
    """incidence_deg of a depth map (any resolution of the view) at a pixel of ``camera``."""
    row, col = _map_pixel(camera, depth_m.shape, pixel)
    return float(incidence_deg(camera.scaled(depth_m.shape[1], depth_m.shape[0]), depth_m)[row, col])


def explain_attempt(touch, result, tissue, std_m: np.ndarray, depth_m: np.ndarray) -> dict:
    """What one attempt past the limit pressed, and what its controller's map showed there (see the docstring)."""
    from probemde_core.arm.probe import ground_truth_depth

    arm = next(a for a in touch.arms if a.cfg.name == result.arm)
    points, radius = arm.true_body(result.actuators)
    press = radius[None] - touch.scene.signed_distance(points.reshape(-1, 3)).reshape(points.shape[:2])
    sample, q = np.unravel_index(np.argmax(press), press.shape)
    nominal = arm.nominal_body(result.actuators[sample:sample + 1])[0][0, q]
    uv, _ = touch.camera.project(nominal[None])
    in_view = bool(nominal[2] > 0 and touch.camera.contains(uv)[0])
    out = {"seed": touch.scene.seed, "arm": result.arm, "status": result.status, "pixel": list(result.pixel),
           "press_mm": round(float(press[sample, q]) * 1e3, 3),
           # the attempt's own figure: deeper where a first probe felt tissue on the standoff approach (its samples
           # are not the result's, so press_mm and what follows describe the second probe)
           "attempt_press_mm": round(float(result.max_body_penetration_m) * 1e3, 3),
           "body_point": int(q), "of_points": press.shape[1],
           "in_view": in_view, "body_pixel": [round(float(x), 1) for x in uv[0]],
           "map_sd_mm": round(float(tissue.signed_distance(nominal[None])[0]) * 1e3, 3),
           "grazing_deg": round(_incidence_at(touch.camera, depth_m, result.pixel), 1)}
    if in_view:
        row, col = _map_pixel(touch.camera, depth_m.shape, uv[0])
        out.update(predicted_depth_mm=round(float(depth_m[row, col]) * 1e3, 2),
                   std_mm=round(float(std_m[row, col]) * 1e3, 3),
                   true_depth_mm=round(ground_truth_depth(touch.scene, touch.camera, uv[0]) * 1e3, 2))
    return out


def explain(args: argparse.Namespace) -> int:
    import torch

    from probemde_core.arm.touch import ArmTouch
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.model.ensemble import Ensemble, arm_touch_weights
    from probemde_core.planning import with_arm_touch_options
    from probemde_core.sensing.arm_sensor import ArmSensor

    class KeepingTouch(ArmTouch):
        """The arms as the benchmark's sensor, keeping each probe with the map and std its controller checked."""

        def see(self, depth_m, std_m):
            super().see(depth_m, std_m)
            self.seen = (np.asarray(depth_m, dtype=np.float64), np.asarray(std_m, dtype=np.float64))

        def __call__(self, pixels):
            n = len(self.results)
            rows = super().__call__(pixels)
            self.kept += [(r, self.tissue, *self.seen) for r in self.results[n:]]
            return rows

    class KeepingSensor(ArmSensor):
        def toucher(self, frame, strategy):
            touch = super().toucher(frame, strategy)
            touch.__class__, touch.kept = KeepingTouch, []
            self.touches.append(touch)
            return touch

    torch.set_num_threads(1)
    lo, hi = args.seeds
    bm.check_seeds(range(lo, hi), args.split)
    cfgs = rule_configs(args.k[0], args.margin_m, args.free_radius_m, args.unseen_m, args.unseen_tissue)
    limit = min(c.safety.max_body_penetration_m for c in cfgs)
    ensemble = Ensemble.load(args.weights or arm_touch_weights())
    for seed in range(lo, hi):
        world = KeepingSensor(cfgs, seed=0)
        world.touches = []
        bm.run_benchmark(ensemble, [seed], strategies=[args.strategy], split=args.split, world=world,
                         planner_config=with_arm_touch_options({}, [args.strategy]), retries=args.retries)
        for touch in world.touches:
            for result, tissue, depth, std in touch.kept:
                if result.max_body_penetration_m > limit and len(result.actuators):
                    print(json.dumps(explain_attempt(touch, result, tissue, std, depth)), flush=True)
    return 0


def reach(args: argparse.Namespace) -> int:
    from probemde_core.arm.arm_config import UNSEEN_TISSUE, load_arm_configs
    from probemde_core.arm.workspace import reachability_mask
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.sim.scene import make_scene, render_frame

    lo, hi = args.seeds
    bm.check_seeds(range(lo, hi), args.split)
    models = {m: [c.replace(**{"safety.unseen_tissue": m}) for c in load_arm_configs()] for m in UNSEEN_TISSUE}
    for margin in args.margin_m or ():
        over = {"safety.unseen_tissue": "wall", "safety.body_margin_m": margin}
        models[f"wall, body margin {margin * 1e3:.2f} mm"] = [c.replace(**over) for c in load_arm_configs()]
    counts = {m: [] for m in models}
    for seed in range(lo, hi):
        frame = render_frame(make_scene(seed, 0, kind=args.scene_kind), args.resolution, args.resolution)
        for m, cfgs in models.items():
            counts[m].append(int(reachability_mask(frame.camera, frame.depth, cfgs).sum()))
    pixels = args.resolution ** 2
    print(f"| unseen tissue | reached share of {hi - lo} views ({args.scene_kind}, {args.resolution}x{args.resolution}) "
          "| views with nothing reached | views changed against nearest |")
    print("|---|---:|---:|---:|")
    for m, c in counts.items():
        changed = sum(a != b for a, b in zip(c, counts["nearest"]))
        print(f"| {m} | {100 * sum(c) / (pixels * len(c)):.1f} % | {sum(x == 0 for x in c)} | {changed} |")
    return 0


def summarise(docs: list[dict]) -> dict:
    """One rule's figures over its chunks (see the module's docstring)."""
    strategy = docs[0]["config"]["strategies"][0]
    limit = docs[0]["config"]["max_body_penetration_m"]
    press, attempts, contacts, absrel, rmse, seeds, past = [], [], [], [], [], [], []
    stops: dict[str, int] = {}
    for d in docs:
        per = d["per_scene"][strategy]
        seeds += per["seeds"]
        press += [p for scene in per["body_press_m"] for p in scene]
        past += [sum(p > limit for p in scene) for scene in per["body_press_m"]]
        attempts += [a[-1] for a in per["attempts"]]
        contacts += [c[-1] for c in per["contacts"]]
        absrel += [m[-1]["abs_rel"] for m in per["metrics"]]
        rmse += [m[-1]["rmse"] for m in per["metrics"]]
        for kind, n in d["safety_stops"].get(strategy, {}).items():
            stops[kind] = stops.get(kind, 0) + n
    press_arr = np.asarray(press)
    mean, ci = mean_ci95(absrel)
    return {"scenes": len(seeds), "seeds": [min(seeds), max(seeds) + 1], "attempts": len(press),
            "max_press_m": float(press_arr.max()), "p99_press_m": float(np.percentile(press_arr, 99)),
            "past_limit": int((press_arr > limit).sum()), "limit_m": limit,
            "contacts_per_attempt": float(sum(contacts) / sum(attempts)),
            "attempts_per_scene": float(np.mean(attempts)), "contacts_per_scene": float(np.mean(contacts)),
            "body_stops": stops.get("body", 0), "tip_stops": stops.get("tip", 0),
            "abs_rel_final": mean, "abs_rel_final_ci95": ci,
            "body_margin_std": docs[0]["config"]["body_margin_std"],
            "body_margin_m": docs[0]["config"]["body_margin_m"],
            "free_radius_m": docs[0]["config"].get("free_radius_m"),
            "unseen_clearance_m": docs[0]["config"].get("unseen_clearance_m"),
            "unseen_tissue": docs[0]["config"].get("unseen_tissue", "nearest"),
            "per_scene": {"seeds": seeds, "past_limit": past, "contacts": contacts, "abs_rel": absrel,
                          "rmse_m": rmse}}


def paired_with(rule: dict, baseline: dict) -> dict:
    """Paired differences (rule − baseline, per scene; paired_runs.paired) of the attempts past the limit, the
    contacts and AbsRel and RMSE after the budget, over the scenes both rules ran."""
    from probemde_core.evaluation.paired_runs import paired

    a, b = baseline["per_scene"], rule["per_scene"]
    common = sorted(set(a["seeds"]) & set(b["seeds"]))
    pick = lambda per, key: np.array([per[key][per["seeds"].index(s)] for s in common], dtype=float)  # noqa: E731
    return {"scenes": len(common), **{key: paired(pick(a, key), pick(b, key))
                                      for key in ("past_limit", "contacts", "abs_rel", "rmse_m")}}


def report(args: argparse.Namespace) -> int:
    chunks: dict[str, dict[str, Path]] = {}                 # rule -> chunk file name -> its first folder's file
    for out in args.out:
        if not out.is_dir():
            raise SystemExit(f"error: {out} is not a folder of rules")
        for folder in sorted(p for p in out.iterdir() if p.is_dir()):
            for path in sorted(folder.glob("chunk_*.json")):
                chunks.setdefault(folder.name, {}).setdefault(path.name, path)
    rows = {name: summarise([json.loads(p.read_text()) for _, p in sorted(files.items())])
            for name, files in sorted(chunks.items())}
    if not rows:
        raise SystemExit(f"error: no chunks under {', '.join(map(str, args.out))}")
    print("| rule (folder: k; margin mm) | scenes | attempts | deepest real body press mm | 99th pct mm | "
          "past the limit | contacts / attempt | body / tip stops | attempts / contacts per scene | "
          "AbsRel after the budget |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name}: k={r['body_margin_std']:g}; {r['body_margin_m'] * 1e3:.2f} | {r['scenes']} | "
              f"{r['attempts']} | {r['max_press_m'] * 1e3:.3f} | {r['p99_press_m'] * 1e3:.3f} | {r['past_limit']} "
              f"({100 * r['past_limit'] / r['attempts']:.2f} %) | {r['contacts_per_attempt']:.3f} | "
              f"{r['body_stops']} / {r['tip_stops']} | {r['attempts_per_scene']:.1f} / {r['contacts_per_scene']:.1f} | "
              f"{r['abs_rel_final']:.4f}"
              + ("" if r["abs_rel_final_ci95"] is None else f" ± {r['abs_rel_final_ci95']:.4f}") + " |")
    if args.baseline is not None:
        if args.baseline not in rows:
            raise SystemExit(f"error: no rule '{args.baseline}' under {', '.join(map(str, args.out))} "
                             f"(rules: {', '.join(rows)})")
        print(f"\nPaired against {args.baseline} (rule − baseline per scene, mean ± 95 % CI, paired t-test p):\n")
        print("| rule | scenes | attempts past the limit | contacts | AbsRel after the budget | RMSE mm |")
        print("|---|---:|---:|---:|---:|---:|")
        fmt = lambda d, scale=1.0, digits=2: (f"{d['diff'] * scale:+.{digits}f} ± {d['ci95'] * scale:.{digits}f} "  # noqa: E731
                                              f"(p {d['p']:.2g})")
        for name, r in rows.items():
            if name == args.baseline:
                continue
            c = paired_with(r, rows[args.baseline])
            r["paired_with_" + args.baseline] = c
            print(f"| {name} | {c['scenes']} | {fmt(c['past_limit'])} | {fmt(c['contacts'], digits=1)} | "
                  f"{fmt(c['abs_rel'], digits=4)} | {fmt(c['rmse_m'], 1e3, 3)} |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def _rule_options(ap: argparse.ArgumentParser) -> None:
    """The options that say which scenes and which body-check rule (``run`` and ``explain``)."""
    ap.add_argument("--seeds", type=_seeds, required=True, help="half-open seed range A:B")
    ap.add_argument("--split", choices=("val", "test"), default="val",
                    help="the split the seeds must lie in (default val: choose on validation only)")
    ap.add_argument("--k", type=_ks, default=[None],
                    help="comma-separated safety.body_margin_std values (default: config/arm.yaml's; explain "
                    "takes the first)")
    ap.add_argument("--margin-m", type=float, default=None, help="safety.body_margin_m (default: config/arm.yaml)")
    ap.add_argument("--free-radius-m", type=float, default=None,
                    help="safety.free_radius_m (default: config/arm.yaml)")
    ap.add_argument("--unseen-m", type=float, default=None,
                    help="safety.unseen_clearance_m (default: config/arm.yaml)")
    ap.add_argument("--unseen-tissue", choices=("nearest", "wall"), default=None,
                    help="safety.unseen_tissue (default: config/arm.yaml)")
    ap.add_argument("--strategy", default=STRATEGY, help=f"the planner (default {STRATEGY}, the session's)")
    ap.add_argument("--retries", type=int, default=RETRIES, help=f"re-plans per iteration (default {RETRIES})")
    ap.add_argument("--weights", default=None, help="ensemble (default: the arm-touch ensemble)")


def _seeds(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B, got '{text}'") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"empty seed range '{text}'")
    return lo, hi


def _numbers(text: str, lo: float, hi: float, what: str) -> list[float]:
    """Comma-separated numbers, each in [lo, hi]; an argparse error that names ``what`` otherwise."""
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None
    if not all(lo <= v <= hi for v in values):
        raise argparse.ArgumentTypeError(f"each {what} must be in [{lo:g}, {hi:g}]")
    return values


def _margins(text: str) -> list[float]:
    return _numbers(text, 0.0, 0.005, "margin (m)")


def _ks(text: str) -> list[float]:
    return _numbers(text, 0.0, 10.0, "k")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="benchmark the seeds under each rule, chunk by chunk (resumable)")
    e = sub.add_parser("explain", help="rerun scenes under one rule and print what each attempt past the limit "
                       "pressed and what its map showed there")
    for q in (r, e):
        _rule_options(q)
    r.add_argument("--out", type=Path, required=True, help="folder of the rules' chunk JSONs")
    r.add_argument("--chunk", type=int, default=5, help="scenes per chunk (default 5)")
    r.add_argument("--jobs", type=int, default=1, help="scenes at once (default 1)")
    r.set_defaults(func=run)
    e.set_defaults(func=explain)
    a = sub.add_parser("reach", help="the share of each view the arms reach with each model of unseen tissue")
    a.add_argument("--seeds", type=_seeds, required=True, help="half-open seed range A:B")
    a.add_argument("--split", choices=("val", "test"), default="val", help="the split the seeds must lie in")
    a.add_argument("--scene-kind", default="airway", help="scene source (airway, mesh for the shipped mesh, or mesh:PATH; default airway)")
    a.add_argument("--resolution", type=int, default=64, help="image side in pixels (default 64)")
    a.add_argument("--margin-m", type=_margins, default=None,
                   help="comma-separated safety.body_margin_m values: also a row per value with the wall")
    a.set_defaults(func=reach)
    p = sub.add_parser("report", help="the rules' figures over their chunks")
    p.add_argument("out", type=Path, nargs="+",
                   help="folders of rules (as run's --out); a rule's chunks are gathered from all of them")
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    p.add_argument("--baseline", default=None,
                   help="a rule's folder name (e.g. k0): also compare every other rule with it, paired by scene")
    p.set_defaults(func=report)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
