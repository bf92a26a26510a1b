"""Where the arms' probes fail against how wrong the prediction was there: is a tube-body safety stop a probe
whose true surface lies deeper than the predicted one (the tip goes on past it and drags the tubes into the
predicted walls), shallower, or neither?

    python -m bench.stop_causes [--seeds 100000:100012] [--targets 25] [--weights DIR] [--figure PNG]

Per validation scene: the arm ensemble's prediction from the image alone, ``--targets`` random pixels of its
reach mask (both arms, tube-body check), probed once each by fresh simulated arms that check their bodies against
that prediction (as the benchmark's first iteration). For every probe: how it ended, the depth error
gt - predicted at its pixel (positive: the surface is deeper than predicted) and how obliquely its ray meets the
true surface (the angle to the surface normal). Pooled over the scenes.
"""
from __future__ import annotations

import argparse
import datetime
import platform

import numpy as np

from probemde_core.arm.body import std_of_m
from probemde_core.sensing.arm_sensor import ArmWorld
from probemde_core.model.ensemble import Ensemble

from bench.validation import arm_study_weights

#: |gt - predicted| above this counts as a wrong prediction at the pixel (m)
WRONG_M = 0.5e-3
#: finite-difference step for the true surface's normal (m)
NORMAL_STEP_M = 2e-5


def incidence_deg(scene, ray: np.ndarray, depth_m: float) -> float:
    """Angle (degrees) between a unit camera ray and the true surface normal where it meets the surface at
    ``depth_m`` along z: 0 head-on, near 90 grazing."""
    p = ray * (depth_m / ray[2])
    steps = np.eye(3) * NORMAL_STEP_M
    grad = (scene.signed_distance(p + steps) - scene.signed_distance(p - steps)) / (2 * NORMAL_STEP_M)
    cos = abs(float(grad @ ray)) / max(float(np.linalg.norm(grad)), 1e-12)
    return float(np.degrees(np.arccos(min(cos, 1.0))))


def scene_probes(ensemble, world: ArmWorld, seed: int, targets: int
                 ) -> tuple[list[tuple[str, float, float, float]], list[tuple[float, float]]]:
    """(outcome, gt - predicted depth at the pixel in m, the same in predicted std, incidence in degrees) for
    each probe of one scene, and (true tip's z at the stop - predicted, gt - that z) in m for each safety stop."""
    w, h = ensemble.resolution
    frame = world.render(seed, w, h)
    prediction = ensemble.predict(np.asarray(frame.rgb), np.zeros((0, 3)), gradient=False)
    v, u = np.nonzero(world.allowed(frame)(prediction))
    if not len(u):
        return [], []
    pick = np.random.default_rng(seed).choice(len(u), size=min(targets, len(u)), replace=False)
    touch = world.toucher(frame, "stop_causes")
    touch.see(prediction.depth, std_of_m(prediction.variance))
    touch(np.stack([u[pick], v[pick]], axis=1).astype(np.float64))
    gt = np.asarray(frame.depth, dtype=np.float64)
    std = np.sqrt(np.asarray(prediction.variance, dtype=np.float64))
    out, stops = [], []
    for r in touch.results:
        col, row = int(round(r.pixel[0])), int(round(r.pixel[1]))
        name = f"safety_stop ({r.safety_stop})" if r.status == "safety_stop" else r.status
        error = float(gt[row, col] - prediction.depth[row, col])
        angle = incidence_deg(touch.scene, np.asarray(r.ray_m), float(gt[row, col])) \
            if r.ray_m is not None and np.isfinite(gt[row, col]) else np.nan
        out.append((name, error, error / float(std[row, col]), angle))
        if r.status == "safety_stop" and len(r.tip_path_m) and r.ray_m is not None:
            z = float(np.asarray(r.tip_path_m)[-1] @ np.asarray(r.ray_m)) * float(np.asarray(r.ray_m)[2])
            stops.append((z - float(prediction.depth[row, col]), gt[row, col] - z))
    return out, stops


def save_figure(rows: list[tuple[str, float, float, float]], path: str, title: str) -> None:
    """Histograms of gt - predicted depth (mm) at the probed pixels, one per outcome, on a shared axis (clipped to
    the pooled 1st-99th percentile, so the outer bins hold the tails)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    names = sorted({n for n, *_ in rows}, key=lambda n: (n != "contact", n))
    errors = {n: np.asarray([x for m, x, *_ in rows if m == n]) * 1e3 for n in names}
    lo, hi = np.percentile(np.concatenate(list(errors.values())), [1, 99])
    bins = np.linspace(lo, hi, 41)
    fig, axes = plt.subplots(len(names), 1, figsize=(6.4, 1.6 * len(names) + 0.8), sharex=True)
    for ax, n in zip(np.atleast_1d(axes), names):
        e = errors[n]
        colour = "tab:blue" if n == "contact" else "tab:red" if n.startswith("safety_stop") else "tab:orange"
        ax.hist(np.clip(e, lo, hi), bins=bins, color=colour, alpha=0.8)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.axvline(float(np.median(e)), color="k", ls="--", lw=0.8)
        ax.set_ylabel("probes")
        ax.set_title(f"{n}: {len(e)} probes, median {np.median(e):+.2f} mm", fontsize=9, loc="left")
    np.atleast_1d(axes)[-1].set_xlabel("true − predicted depth at the probed pixel (mm; > 0: deeper than predicted)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100012", help="validation scene seeds lo:hi (default 100000:100012)")
    p.add_argument("--targets", type=int, default=25, help="random reachable targets per scene (default 25)")
    p.add_argument("--weights", default=None, help="ensemble (default: $PROBEMDE_WEIGHTS, "
                   "else bench.validation.ARM_STUDY_WEIGHTS)")
    p.add_argument("--figure", default=None, metavar="PNG", help="also write the error histograms per outcome here")
    a = p.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split(":"))
    ensemble = Ensemble.load(arm_study_weights(a.weights))
    world = ArmWorld(seed=0)
    rows, stop_gaps = [], []
    for seed in range(lo, hi):
        probes, stops = scene_probes(ensemble, world, seed, a.targets)
        rows += probes
        stop_gaps += stops
    w, h = ensemble.resolution
    print(f"{hi - lo} validation scenes {lo}-{hi - 1}, {a.targets} random targets each from the predicted reach, "
          f"{w}x{h}, both arms, body check; {platform.machine()} CPU, {datetime.date.today().isoformat()}")
    print("| outcome | probes | gt − predicted, median mm | 10–90 % mm | deeper by > 0.5 mm "
          "| shallower by > 0.5 mm "
          "| in predicted std, median | 10–90 % | incidence, median | 10–90 % |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in sorted({n for n, *_ in rows}):
        e = np.asarray([x for n, x, _, _ in rows if n == name]) * 1e3
        z = np.asarray([x for n, _, x, _ in rows if n == name])
        angle = np.asarray([x for n, _, _, x in rows if n == name])
        lo10, hi90 = np.percentile(e, [10, 90])
        z10, z90 = np.percentile(z, [10, 90])
        a10, a50, a90 = np.nanpercentile(angle, [10, 50, 90]) if np.isfinite(angle).any() else (np.nan,) * 3
        print(f"| {name} | {len(e)} | {np.median(e):+.2f} | {lo10:+.2f} to {hi90:+.2f} | "
              f"{100 * np.mean(e > WRONG_M * 1e3):.0f} % | {100 * np.mean(e < -WRONG_M * 1e3):.0f} % | "
              f"{np.median(z):+.2f} | {z10:+.2f} to {z90:+.2f} | {a50:.0f}° | {a10:.0f}–{a90:.0f}° |")
    if stop_gaps:
        past, short = (np.asarray(x) * 1e3 for x in zip(*stop_gaps))
        print(f"safety stops: the tip stopped a median {np.median(past):+.2f} mm "
              f"(10-90 % {np.percentile(past, 10):+.2f}"
              f" to {np.percentile(past, 90):+.2f}) past the predicted surface, {np.median(short):.2f} mm "
              f"({np.percentile(short, 10):+.2f} to {np.percentile(short, 90):+.2f}) short of the true one (z)")
    if a.figure:
        save_figure(rows, a.figure, f"{hi - lo} validation scenes {lo}-{hi - 1}, {a.targets} random targets each\n"
                                    f"in the predicted reach, both arms, {w}x{h}; dashed: median")
        print(f"figure: {a.figure}")
    print(f"command: python -m bench.stop_causes --seeds {a.seeds} --targets {a.targets}"
          + (f" --weights {a.weights}" if a.weights else "") + (f" --figure {a.figure}" if a.figure else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
