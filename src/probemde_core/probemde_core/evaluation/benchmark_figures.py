"""Benchmark figures (matplotlib, Agg, no pyplot state): error vs probes and vs simulated probing seconds,
planning time, calibration of U, the paper's Fig. 4."""
from __future__ import annotations

import os
import zlib
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..planning import planner_colour
from .benchmark_report import MM_METRICS, strategy_label
from ..config import split_seed_ranges
from ..io_utils import atomic_write

#: the RGB-only baseline's colour (the planners' colours are their own: planning.planner_colour)
NO_SPARSE_COLOUR = "#2ca02c"
#: Colours for planners that name none, picked by a hash of the name.
SPARE_COLOURS = ("#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#1a55ff", "#6b8e23")


def colour(strategy: str) -> str:
    """The strategy's colour in every figure: its own, else a spare one fixed by its name."""
    if strategy == "no_sparse":
        return NO_SPARSE_COLOUR
    return planner_colour(strategy) or SPARE_COLOURS[zlib.crc32(strategy.encode()) % len(SPARE_COLOURS)]


def _save(fig: Figure, path: str | os.PathLike) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight"))


def plot_metrics_vs_probes(doc: dict[str, Any], path: str | os.PathLike,
                           keys: tuple[str, ...] = ("abs_rel", "rmse")) -> None:
    """AbsRel and RMSE (mm) against number of probes per strategy, 95 % CI bands; no_sparse dashed."""
    fig = Figure(figsize=(5.2 * len(keys), 4.0))
    axes = fig.subplots(1, len(keys), squeeze=False)[0]
    for ax, key in zip(axes, keys):
        scale = MM_METRICS.get(key, 1.0)
        for s, entries in doc["results"].items():
            mean = np.array([np.nan if e["mean"][key] is None else e["mean"][key] for e in entries]) * scale
            half = np.array([np.nan if e["ci95"][key] is None else e["ci95"][key] for e in entries]) * scale
            if s == "no_sparse":
                ax.axhline(mean[0], color=colour(s), ls="--", lw=1.2, label=strategy_label(s))
                continue
            probes = [e["probes"] for e in entries]
            ax.plot(probes, mean, "-o", ms=3, color=colour(s), label=strategy_label(s))
            if np.isfinite(half).any():
                ax.fill_between(probes, mean - half, mean + half, color=colour(s), alpha=0.15, lw=0)
        ax.set_xlabel("number of probes")
        ax.set_ylabel({"abs_rel": "AbsRel", "rmse": "RMSE (mm)", "sq_rel": "SqRel (mm)"}.get(key, key))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{doc['config'].get('scenes')} {doc['config'].get('split') or ''} scenes, mean ± 95 % CI")
    _save(fig, path)


def plot_metrics_vs_seconds(runs: dict[str, dict[str, Any]], path: str | os.PathLike,
                            keys: tuple[str, ...] = ("abs_rel", "rmse")) -> None:
    """AbsRel and RMSE (mm) against the mean simulated probing seconds per strategy, for one or more arm runs
    ({label: benchmark doc}; one line style per run): accuracy per second of surgery, not per probe."""
    styles = ("-o", "--s", ":^", "-.v")
    fig = Figure(figsize=(5.2 * len(keys), 4.0))
    axes = fig.subplots(1, len(keys), squeeze=False)[0]
    for ax, key in zip(axes, keys):
        scale = MM_METRICS.get(key, 1.0)
        for i, (label, doc) in enumerate(runs.items()):
            if not doc.get("probing_seconds"):
                raise ValueError(f"run '{label}' has no simulated probing seconds (a benchmark with --probe arm has)")
            for s, seconds in doc["probing_seconds"].items():
                mean = np.array([np.nan if e["mean"][key] is None else e["mean"][key]
                                 for e in doc["results"][s]]) * scale
                name = strategy_label(s) + (f", {label}" if len(runs) > 1 else "")
                ax.plot(seconds["mean"], mean, styles[i % len(styles)], ms=3, color=colour(s), label=name)
        ax.set_xlabel("simulated probing time (s)")
        ax.set_ylabel({"abs_rel": "AbsRel", "rmse": "RMSE (mm)", "sq_rel": "SqRel (mm)"}.get(key, key))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    first = next(iter(runs.values()))["config"]
    fig.suptitle(f"{first.get('scenes')} {first.get('split') or ''} scenes, means after each iteration")
    _save(fig, path)


def plot_planning_time(doc: dict[str, Any], path: str | os.PathLike) -> None:
    """Median planning time per iteration per strategy (p95 whisker), against the ensemble's own time."""
    per = {s: v for s, v in doc["timing"]["strategies"].items() if s != "no_sparse"}
    names = list(per)
    med = np.array([per[s]["planning_per_iteration"]["median_ms"] or 0.0 for s in names])
    p95 = np.array([per[s]["planning_per_iteration"]["p95_ms"] or 0.0 for s in names])
    fig = Figure(figsize=(6.5, 3.8))
    ax = fig.subplots()
    x = np.arange(len(names))
    ax.bar(x, med, color=[colour(s) for s in names], yerr=[np.zeros_like(med), p95 - med], capsize=3)
    single = (doc["timing"].get("ensemble_single_prediction") or {}).get("median_ms")
    if single:
        ax.axhline(single, color="k", ls="--", lw=1, label=f"ensemble prediction + gradient ({single:.0f} ms)")
        ax.legend(fontsize=8)
    ax.set_xticks(x, [strategy_label(s).replace(" (Ours)", "") for s in names], rotation=20, fontsize=8)
    ax.set_ylabel("planning time per iteration (ms)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(0.0, 2.0 * max([single or 0.0, float(p95.max(initial=0.0)), 1.0]))
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)


def plot_calibration(doc: dict[str, Any], path: str | os.PathLike) -> None:
    """Observed vs nominal coverage of the ensemble's std (0 and final probes per strategy; diagonal = calibrated).

    Left: the calibration curves; right: observed minus nominal, where small differences between strategies show.
    """
    per = {s: v for s, v in ((doc.get("uncertainty") or {}).get("strategies") or {}).items() if v["entries"]}
    fig = Figure(figsize=(11.0, 4.4))
    ax, dx = fig.subplots(1, 2)
    ax.plot([0, 1], [0, 1], color="k", lw=0.8, ls=":", label="calibrated (observed = nominal)")
    dx.axhline(0.0, color="k", lw=0.8, ls=":")
    firsts = [v["entries"][0] for v in per.values()]
    shared = bool(firsts) and all(f == firsts[0] for f in firsts)

    def curve(entry: dict, **style: Any) -> None:
        cal = entry["calibration"]
        nominal = np.asarray(cal["nominal"], dtype=np.float64)
        observed = np.array([np.nan if o is None else o for o in cal["observed_mean"]], dtype=np.float64)
        ax.plot(nominal, observed, **style)
        style.pop("label", None)
        dx.plot(nominal, observed - nominal, **style)

    if shared:
        curve(firsts[0], color="k", ls="--", marker="s", ms=3, lw=1.2, label="0 probes (all strategies)")
    for s, v in per.items():
        if not shared:
            curve(v["entries"][0], color=colour(s), ls="--", marker="s", ms=3, lw=1.0, alpha=0.7,
                  label=f"{strategy_label(s)}, 0 probes")
        last = v["entries"][-1]
        curve(last, color=colour(s), ls="-", marker="o", ms=3, lw=1.4,
              label=f"{strategy_label(s)}, {last['probes']} probes")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("nominal coverage p (|error| ≤ z_p · std)")
    ax.set_ylabel("observed share of pixels")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    dx.set_xlim(0, 1)
    dx.set_xlabel("nominal coverage p")
    dx.set_ylabel("observed − nominal (below 0: overconfident)")
    dx.grid(alpha=0.3)
    c = doc.get("config") or {}
    fig.suptitle(f"Calibration of the ensemble std over {c.get('scenes')} {c.get('split') or ''} scenes "
                 "(mean across scenes)", fontsize=10)
    _save(fig, path)


#: how Fig. 4's title names a scene's split (config/dataset.yaml seed_ranges)
SPLIT_WORDS = {"train": "training", "val": "validation", "test": "test"}


def scene_split(seed: int) -> str | None:
    """The split whose seed range holds ``seed`` (config/dataset.yaml), or None when none does."""
    return next((name for name, (lo, hi) in split_seed_ranges().items() if lo <= int(seed) < hi), None)


def scene_figure_title(scene: Any, strategy: str, split: str | None = None) -> str:
    """Fig. 4's title: the planner, the scene with the split it came from (``split``, else the one whose seed range
    holds it), and its AbsRel and RMSE before and after probing."""
    run = scene.runs[strategy]
    split = split or scene_split(scene.seed)
    where = f"{SPLIT_WORDS.get(split, split)} scene" if split else "scene"
    m0, m1 = run.metrics[0], run.metrics[-1]
    return (f"{strategy_label(strategy)} on {where} {scene.seed}: AbsRel {m0['abs_rel']:.3f} -> "
            f"{m1['abs_rel']:.3f}, RMSE {m0['rmse'] * 1e3:.2f} -> {m1['rmse'] * 1e3:.2f} mm")


def plot_scene_figure(scene: Any, path: str | os.PathLike, strategy: str = "probemde",
                      split: str | None = None) -> None:
    """The paper's Fig. 4: RGB and ground truth; variance and prediction at 0 and at the final probe count.

    ``scene`` is a benchmark.SceneResult run with arrays kept; ``split`` the split it came from (default: the one
    whose seed range holds it), named in the title. Probe locations (all touched so far) are marked on the final
    variance and prediction. Depth in mm, variance as std dev in mm.
    """
    run = scene.runs.get(strategy)
    if run is None or not run.predictions or scene.rgb is None:
        raise ValueError(f"scene {scene.seed} has no kept predictions for '{strategy}'")
    first, last = run.predictions[0], run.predictions[-1]
    gt_mm = scene.depth_gt * 1e3
    depth_lim = (np.nanpercentile(gt_mm, 1), np.nanpercentile(gt_mm, 99))
    std0, std1 = np.sqrt(first.variance) * 1e3, np.sqrt(last.variance) * 1e3
    std_lim = (0.0, float(np.nanpercentile(std0, 99.5)) or 1.0)
    px = np.concatenate(run.pixels) if run.pixels else np.zeros((0, 2))
    fig = Figure(figsize=(10.5, 6.6))
    ax = fig.subplots(2, 3)
    panels = [
        (ax[0, 0], scene.rgb, None, None, "RGB"),
        (ax[1, 0], gt_mm, "viridis", depth_lim, "ground truth depth (mm)"),
        (ax[0, 1], std0, "magma", std_lim, "ensemble std, 0 probes (mm)"),
        (ax[1, 1], first.depth * 1e3, "viridis", depth_lim, "prediction, 0 probes (mm)"),
        (ax[0, 2], std1, "magma", std_lim, f"ensemble std, {run.probes[-1]} probes (mm)"),
        (ax[1, 2], last.depth * 1e3, "viridis", depth_lim, f"prediction, {run.probes[-1]} probes (mm)"),
    ]
    for a, img, cmap, lim, title in panels:
        im = a.imshow(img, cmap=cmap, vmin=None if lim is None else lim[0], vmax=None if lim is None else lim[1])
        a.set_title(title, fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
        if cmap is not None:
            fig.colorbar(im, ax=a, fraction=0.046, pad=0.03)
    for a in (ax[0, 2], ax[1, 2]):
        a.scatter(px[:, 0], px[:, 1], s=16, facecolors="none", edgecolors="cyan", linewidths=1.0)
    fig.suptitle(scene_figure_title(scene, strategy, split), fontsize=10)
    _save(fig, path)
