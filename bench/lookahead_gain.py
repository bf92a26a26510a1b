"""Fit look-ahead's surrogate (planning.touch_gain) to an ensemble's own hallucinated gains, and check it.

    python -m bench.lookahead_gain generate --seeds 50000:50300 --weights standard --out runs/lookahead_gain/standard.npz
    python -m bench.lookahead_gain fit runs/lookahead_gain/standard.npz --out src/.../weights/standard/lookahead_gain.json
    python -m bench.lookahead_gain check runs/lookahead_gain/standard.npz

generate: on training-split scenes past those the shipped ensembles trained on, with 0, 5, 10, 15 or 20 spaced
random exact touches, the exact gain (look-ahead's relative objective now minus after one touch at the mean) at 48
random free pixels, and the surrogate's features there. fit: the quadratic ridge regression over every state.
check: fitted on four fifths of the scenes, on the last fifth the within-image Spearman correlation with the exact
gains and the exact gain of the surrogate's best pixel over the best of the 48 (a random pick, and the best of 16
as look-ahead's default pool, beside it).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

#: candidate pixels per state, and the touch counts drawn from
CANDIDATES, TOUCH_COUNTS = 48, (0, 5, 10, 15, 20)


def state_gains(seed: int, ensemble, world) -> dict:
    """One state: the exact gains at CANDIDATES random free pixels of scene ``seed`` and the features there."""
    from probemde_core.planning import make_planner
    from probemde_core.planning.touch_gain import gain_features, relative_variance

    w, h = ensemble.resolution
    lookahead, spacer = make_planner("lookahead").bind(ensemble), make_planner("spaced_random")
    frame = world.render(seed, w, h)
    allowed = world.allowed(frame)
    rng = np.random.default_rng(seed)
    n = int(rng.choice(TOUCH_COUNTS))
    measured, points = np.zeros((h, w), bool), np.zeros((0, 3))
    pred = ensemble.predict(frame.rgb, points, gradient=False)
    if n:
        px = spacer.select(pred, measured, n, rng, mask=allowed)
        measured[px[:, 1], px[:, 0]] = True
        points = np.column_stack([px, frame.depth[px[:, 1], px[:, 0]]])
        pred = ensemble.predict(frame.rgb, points, gradient=False)
    free = allowed & ~measured
    idx = rng.choice(np.flatnonzero(free), CANDIDATES, replace=False)
    cand = np.column_stack([idx % w, idx // w])
    u_now = lookahead._objective_now(pred, free)
    gain = u_now - lookahead.score(pred, cand, free=free)
    feats = gain_features(relative_variance(pred.variance, pred.depth), pred.depth, measured)
    return {"seed": seed, "touches": n, "cand": cand, "gain": gain.astype(np.float32), "u_now": u_now,
            "features": feats[:, cand[:, 1], cand[:, 0]].T}


def stack_states(states: list[dict]) -> dict[str, np.ndarray]:
    """``state_gains`` of several states as one array per key, as ``generate`` writes them."""
    return {k: np.stack([s[k] for s in states]) for k in states[0]}


def relative_gains(data) -> np.ndarray:
    """(S, C) the exact gains of stacked states (``stack_states`` or a generate .npz) over each state's objective:
    what the surrogate is fitted to."""
    return data["gain"] / data["u_now"][:, None]


def generate(args: argparse.Namespace) -> int:
    from probemde_core.engine import map_tasks
    from probemde_core.model.ensemble import Ensemble
    from probemde_core.sensing.ground_truth import GroundTruthSensor
    from probemde_core.evaluation.benchmark import check_seeds
    from probemde_nodes.cli.common import progress

    seeds = range(*args.seeds)
    check_seeds(seeds, "train")
    ensemble, world = Ensemble.load(args.weights), GroundTruthSensor()
    states = map_tasks(lambda seed: state_gains(seed, ensemble, world), list(seeds), workers=args.jobs,
                       progress=lambda it: progress(it, total=len(seeds), desc="states", unit="state"))
    np.savez_compressed(args.out, **stack_states(states), weights=str(args.weights))
    print(f"wrote {args.out}: {len(states)} states x {CANDIDATES} pixels\n"
          f"reproduce: python -m bench.lookahead_gain generate --seeds {seeds.start}:{seeds.stop} "
          f"--weights {args.weights} "
          f"--jobs {args.jobs} --out {args.out}")
    return 0


def fit(args: argparse.Namespace) -> int:
    from probemde_core.planning.touch_gain import TouchGainModel

    data = np.load(args.data)
    model = TouchGainModel.fit(data["features"], relative_gains(data), ridge=args.ridge,
                               meta={"fitted_on": f"{len(data['seed'])} training-split states, seeds "
                                                  f"{int(data['seed'].min())}-{int(data['seed'].max())}, "
                                                  f"{CANDIDATES} pixels each, ensemble {data['weights']}",
                                     "ridge": args.ridge})
    model.save(args.out)
    print(f"wrote {args.out}\nreproduce: python -m bench.lookahead_gain fit {args.data} --ridge {args.ridge} "
          f"--out {args.out}")
    return 0


def check(args: argparse.Namespace) -> int:
    from scipy.stats import spearmanr
    from probemde_core.planning.touch_gain import TouchGainModel

    data = np.load(args.data)
    x, y = data["features"], relative_gains(data)
    held = np.arange(len(y)) % 5 == 4
    model = TouchGainModel.fit(x[~held], y[~held], ridge=args.ridge)
    pred = model.predict(x[held])
    rho = np.array([spearmanr(g, p)[0] for g, p in zip(y[held], pred)])
    pick = np.array([g[np.argmax(p)] / g.max() for g, p in zip(y[held], pred)])
    rng = np.random.default_rng(0)
    best16 = np.array([np.mean([g[rng.choice(len(g), 16, replace=False)].max() / g.max() for _ in range(50)])
                       for g in y[held]])
    random_pick = np.array([g.mean() / g.max() for g in y[held]])
    print(f"{int(held.sum())} held-out states of {len(y)} (fitted on the rest, ridge {args.ridge})")
    print(f"Spearman(surrogate, exact gain) within an image: {rho.mean():.3f} ± {1.96 * rho.std() / np.sqrt(len(rho)):.3f}")
    print(f"exact gain of the pick / best of {x.shape[1]}: surrogate {pick.mean():.3f}, the ensemble's best of 16 "
          f"{best16.mean():.3f}, a random pixel {random_pick.mean():.3f}")
    print(f"reproduce: python -m bench.lookahead_gain check {args.data} --ridge {args.ridge}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from probemde_nodes.cli.common import seed_range

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", help="exact gains and features on training-split scenes")
    g.add_argument("--seeds", type=seed_range, default=(50000, 50300),
                   help="training-split seed range A:B (default 50000:50300)")
    g.add_argument("--weights", default="standard", help="the ensemble (default: standard)")
    g.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    g.add_argument("--out", required=True, help="the .npz to write")
    for name, helptext in (("fit", "fit the surrogate to every state and write its JSON"),
                           ("check", "fit on four fifths, report on the rest")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("data", help="a generate .npz")
        p.add_argument("--ridge", type=float, default=1.0, help="ridge penalty (default 1)")
        if name == "fit":
            p.add_argument("--out", required=True, help="the JSON to write (lookahead_gain.json in an ensemble)")
    args = ap.parse_args(argv)
    from probemde_core.errors import ProbeMDEError

    try:
        return {"generate": generate, "fit": fit, "check": check}[args.command](args)
    except ProbeMDEError as exc:
        print(f"bench.lookahead_gain: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
