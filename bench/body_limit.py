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
    python -m bench.body_limit report runs/body_limit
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


def summarise(docs: list[dict]) -> dict:
    """One rule's figures over its chunks (see the module's docstring)."""
    strategy = docs[0]["config"]["strategies"][0]
    limit = docs[0]["config"]["max_body_penetration_m"]
    press, attempts, contacts, absrel, seeds = [], [], [], [], []
    stops: dict[str, int] = {}
    for d in docs:
        per = d["per_scene"][strategy]
        seeds += per["seeds"]
        press += [p for scene in per["body_press_m"] for p in scene]
        attempts += [a[-1] for a in per["attempts"]]
        contacts += [c[-1] for c in per["contacts"]]
        absrel += [m[-1]["abs_rel"] for m in per["metrics"]]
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
            "unseen_clearance_m": docs[0]["config"].get("unseen_clearance_m")}


def report(args: argparse.Namespace) -> int:
    rows = {}
    for folder in sorted(p for p in args.out.iterdir() if p.is_dir()):
        docs = [json.loads(p.read_text()) for p in sorted(folder.glob("chunk_*.json"))]
        if docs:
            rows[folder.name] = summarise(docs)
    if not rows:
        raise SystemExit(f"error: no chunks under {args.out}")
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
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def _seeds(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B, got '{text}'") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"empty seed range '{text}'")
    return lo, hi


def _ks(text: str) -> list[float]:
    try:
        ks = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None
    if not all(0 <= k <= 10 for k in ks):
        raise argparse.ArgumentTypeError("each k must be in [0, 10]")
    return ks


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="benchmark the seeds under each rule, chunk by chunk (resumable)")
    r.add_argument("--seeds", type=_seeds, required=True, help="half-open seed range A:B")
    r.add_argument("--split", choices=("val", "test"), default="val",
                   help="the split the seeds must lie in (default val: choose on validation only)")
    r.add_argument("--k", type=_ks, default=[None],
                   help="comma-separated safety.body_margin_std values (default: config/arm.yaml's)")
    r.add_argument("--margin-m", type=float, default=None, help="safety.body_margin_m (default: config/arm.yaml)")
    r.add_argument("--free-radius-m", type=float, default=None,
                   help="safety.free_radius_m (default: config/arm.yaml)")
    r.add_argument("--unseen-m", type=float, default=None,
                   help="safety.unseen_clearance_m (default: config/arm.yaml)")
    r.add_argument("--unseen-tissue", choices=("nearest", "wall"), default=None,
                   help="safety.unseen_tissue (default: config/arm.yaml)")
    r.add_argument("--out", type=Path, required=True, help="folder of the rules' chunk JSONs")
    r.add_argument("--chunk", type=int, default=5, help="scenes per chunk (default 5)")
    r.add_argument("--jobs", type=int, default=1, help="scenes at once (default 1)")
    r.add_argument("--strategy", default=STRATEGY, help=f"the planner (default {STRATEGY}, the session's)")
    r.add_argument("--retries", type=int, default=RETRIES, help=f"re-plans per iteration (default {RETRIES})")
    r.add_argument("--weights", default=None, help="ensemble (default: the arm-touch ensemble)")
    r.set_defaults(func=run)
    p = sub.add_parser("report", help="the rules' figures over their chunks")
    p.add_argument("out", type=Path)
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    p.set_defaults(func=report)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
