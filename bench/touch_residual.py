"""Would correcting the output stop dense clusters of exact touches from hurting? Validation scenes only.

Per scene: 25 and 50 exact touches in a 5-px disc at the pixel of highest zero-touch variance (where greedy variance
goes first; bench.touch_clusters' draw) and 25 random valid pixels; the RMSE change against no touches, as predicted
and with the touches' log residual (ln touched - ln predicted) spread by a Gaussian normalised convolution of each
``--sigma-px`` over the ensemble's mean depth (a prior weight of half a touch: a lone touch moves its neighbourhood
half way). Mean change and paired t-test per case. The lead that became model.touch_correction (which
corrects each member, inside the differentiable path); the ensemble is loaded without its index's correction.

    python -m bench.touch_residual [--seeds 100000:100020] [--weights standard] [--sigma-px 2,4,8]
"""
from __future__ import annotations

import cv2
import numpy as np

from bench.touch_clusters import disc_touches
from bench.validation import validation_parser, validation_seeds

#: the prior's weight, in touches at one pixel
PRIOR_TOUCHES = 0.5


def corrected_depth(depth_m: np.ndarray, touches: np.ndarray, sigma_px: float) -> np.ndarray:
    """``depth_m`` (H, W) times exp of the touches' (n, 3: u, v, depth_m) log residuals, Gaussian-spread."""
    h, w = depth_m.shape
    if not len(touches):
        return depth_m
    u = np.clip(np.rint(touches[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(touches[:, 1]).astype(int), 0, h - 1)
    residual, weight = np.zeros((h, w)), np.zeros((h, w))
    np.add.at(residual, (v, u), np.log(touches[:, 2]) - np.log(depth_m[v, u]))
    np.add.at(weight, (v, u), 1.0)
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), sigma_px, borderType=cv2.BORDER_CONSTANT)  # noqa: E731
    peak = 1.0 / (2 * np.pi * sigma_px ** 2)          # one touch's blurred weight at its own pixel
    return depth_m * np.exp(blur(residual) / (blur(weight) + PRIOR_TOUCHES * peak))


def main(argv: list[str] | None = None) -> int:
    from probemde_core.evaluation.paired_runs import paired
    from probemde_core.metrics import depth_metrics
    from probemde_core.model.ensemble import Ensemble
    from probemde_core.sensing.ground_truth import GroundTruthSensor

    ap = validation_parser(__doc__, default="100000:100020")
    ap.add_argument("--weights", default="standard", help="the ensemble (default: standard)")
    ap.add_argument("--sigma-px", default="2,4,8", help="comma-separated spreads in pixels (default 2,4,8)")
    args = ap.parse_args(argv)
    seeds = validation_seeds(ap, args)
    try:
        sigmas = [float(x) for x in args.sigma_px.split(",")]
    except ValueError:
        ap.error(f"--sigma-px: expected comma-separated numbers, got '{args.sigma_px}'")
    if not all(s > 0 for s in sigmas):
        ap.error("--sigma-px: each spread must be positive")
    ensemble = Ensemble.load(args.weights, touch_correction=False)   # the networks' output, as it was studied
    world = GroundTruthSensor()
    w, h = ensemble.resolution
    cases = ("25 in a 5-px disc", "50 in a 5-px disc", "25 random over the image")
    change = {c: {s: [] for s in [None, *sigmas]} for c in cases}
    for seed in seeds:
        frame = world.render(seed, w, h)
        rgb, gt = np.asarray(frame.rgb), np.asarray(frame.depth, np.float64)
        valid = np.isfinite(gt) & (gt > 0)
        first = ensemble.predict(rgb, np.zeros((0, 3)), gradient=False)
        rng = np.random.default_rng(seed)
        centre = np.unravel_index(int(np.argmax(np.where(valid, first.variance, -np.inf))), gt.shape)[::-1]
        spread = rng.choice(np.flatnonzero(valid), 25, replace=False)
        sets = [disc_touches(gt, centre, 25, 5, rng), disc_touches(gt, centre, 50, 5, rng),
                np.column_stack([spread % w, spread // w, gt.reshape(-1)[spread]]).astype(np.float64)]
        rmse0 = depth_metrics(first.depth, gt)["rmse"]
        for case, touches, pred in zip(cases, sets, ensemble.predict_batch([rgb] * 3, sets, gradient=False)):
            for s in change[case]:
                depth = pred.depth if s is None else corrected_depth(pred.depth, touches, s)
                change[case][s].append(depth_metrics(depth, gt)["rmse"] - rmse0)
        print(f"scene {seed}: done", flush=True)
    print(f"\nRMSE change against no touches, {len(seeds)} validation scenes ({args.weights}, precision "
          f"{ensemble.precision}), mean [mm] (paired t-test p):\n")
    print("| touches | as predicted | " + " | ".join(f"corrected, σ {s:g} px" for s in sigmas) + " |")
    print("| --- |" + " ---: |" * (len(sigmas) + 1))
    for case, row in change.items():
        cells = [f"{1e3 * np.mean(v):+.3f} mm (p {paired(np.zeros(len(v)), np.asarray(v))['p']:.2g})"
                 for v in row.values()]
        print(f"| {case} | " + " | ".join(cells) + " |")
    print(f"\nreproduce: python -m bench.touch_residual --seeds {seeds.start}:{seeds.stop} --weights {args.weights} "
          f"--sigma-px {args.sigma_px}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
