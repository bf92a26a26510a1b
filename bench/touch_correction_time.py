"""What does the touch correction cost? One prediction with its gradient, with and without it, in one run.

On one validation frame at the ensemble's resolution: the median of ``--repeats`` predictions (after one warm-up)
with 0, 25 and 100 random exact touches, the shipped record and none, alternating; the ratio per touch count.

    python -m bench.touch_correction_time [--seeds 100000:100001] [--weights standard] [--repeats 11]
"""
from __future__ import annotations

import time

import numpy as np

from bench.validation import validation_parser, validation_seeds

TOUCHES = (0, 25, 100)


def main(argv: list[str] | None = None) -> int:
    from probemde_core.errors import ProbeMDEError
    from probemde_core.model.ensemble import Ensemble
    from probemde_core.model.sparse import valid_pixels
    from probemde_core.sensing.ground_truth import GroundTruthSensor

    ap = validation_parser(__doc__, default="100000:100001")
    ap.add_argument("--weights", default="standard", help="an ensemble whose index has a touch_correction record "
                    "(default: standard)")
    ap.add_argument("--repeats", type=int, default=11, help="timed predictions per case (default 11)")
    args = ap.parse_args(argv)
    seeds = validation_seeds(ap, args)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    with_it = Ensemble.load(args.weights)
    if with_it.touch_correction is None:
        raise SystemExit(f"error: the ensemble '{args.weights}' has no touch_correction record to time")
    without = Ensemble.load(args.weights, touch_correction=False)
    frame = GroundTruthSensor().render(seeds.start, *with_it.resolution)
    rgb, gt = np.asarray(frame.rgb), np.asarray(frame.depth, np.float64)
    valid = valid_pixels(gt)
    w = gt.shape[1]
    rng = np.random.default_rng(0)
    print(f"one prediction with its gradient, {w}x{gt.shape[0]}, {args.weights} (precision {with_it.precision}), "
          f"validation frame {seeds.start}, median of {args.repeats}:\n")
    print("| touches | without the correction [ms] | with it [ms] | ratio |")
    print("| ---: | ---: | ---: | ---: |")
    for n in TOUCHES:
        flat = rng.choice(valid, n, replace=False)
        touches = np.column_stack([flat % w, flat // w, gt.reshape(-1)[flat]]).astype(np.float64)
        times: dict[str, list[float]] = {"without": [], "with": []}
        try:
            for _ in range(args.repeats + 1):
                for name, ens in (("without", without), ("with", with_it)):
                    t0 = time.perf_counter()
                    ens.predict(rgb, touches)
                    times[name].append(time.perf_counter() - t0)
        except ProbeMDEError as exc:
            raise SystemExit(f"error: {exc}") from None
        a, b = (1e3 * float(np.median(times[k][1:])) for k in ("without", "with"))
        print(f"| {n} | {a:.1f} | {b:.1f} | {b / a:.2f} |")
    print(f"\nreproduce: python -m bench.touch_correction_time --seeds {seeds.start}:{seeds.stop} --weights "
          f"{args.weights} --repeats {args.repeats}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
