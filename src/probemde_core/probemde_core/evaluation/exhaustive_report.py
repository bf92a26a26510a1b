"""Reports of the physical-experiment protocol: the paper's Table II (Markdown) and Fig. 5 (PNG)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .benchmark_report import final_table, per_probe_table, strategy_label
from .exhaustive import ExhaustiveResult, voronoi_depth
from ..errors import ProbeMDEError
from ..io_utils import atomic_write


def check_writable(paths: list[str | os.PathLike | None]) -> None:
    """ProbeMDEError unless every given output could be created (checked before a long job; creates nothing)."""
    for p in paths:
        if p is None:
            continue
        path = Path(p)
        if path.is_dir():
            raise ProbeMDEError(f"output '{path}' is a directory, expected a file path")
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise ProbeMDEError(f"cannot write '{path}': '{parent}' is not a directory")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ProbeMDEError(f"cannot write '{path}': '{parent}' is not writable")


def exhaustive_markdown(doc: dict[str, Any]) -> str:
    """Table II (one row per strategy at the final probe count, best in bold) and AbsRel / RMSE per probe count."""
    c = doc["config"]
    total = c["iterations"] * c["per_iteration"]
    seed = f", scene seed {c['scene_seed']}" if c.get("scene_seed") is not None else ""
    parts = [
        (f"Exhaustive-probing protocol on bag `{c['bag']}`{seed}: {c['recorded_probes']} recorded contacts "
         f"(median spacing {c['probe_spacing_px']:.1f} px on the {c['resolution'][0]}x{c['resolution'][1]} "
         f"ensemble grid). Each strategy adds {c['per_iteration']} probes per iteration for {c['iterations']} "
         f"iterations ({total} in the end), every query snapped to the nearest recorded probe not yet used; "
         f"metrics on the {c['recorded_probes'] - total} recorded probes not given to the model (no dense ground "
         "truth). One scene, so no confidence intervals. **SqRel and RMSE in millimetres**; lower is better "
         "except for δ. Best per column in bold."),
        "", final_table(doc), "",
        "AbsRel (held-out probes) by number of probes:", "", per_probe_table(doc, "abs_rel"), "",
        "RMSE (mm, held-out probes) by number of probes:", "", per_probe_table(doc, "rmse"), "",
    ]
    return "\n".join(parts)


def plot_exhaustive_figure(result: ExhaustiveResult, path: str | os.PathLike, strategy: str = "probemde") -> None:
    """The paper's Fig. 5: RGB and the Voronoi ground truth of the recorded probes; variance (as std dev) and
    prediction at 0 and at the final probe count of ``strategy`` (its predictions must have been kept)."""
    run = result.runs.get(strategy)
    if run is None or len(run.predictions) != len(run.probes):
        raise ValueError(f"no kept predictions for '{strategy}' (run_exhaustive(keep_predictions=...))")
    first, last = run.predictions[0], run.predictions[-1]
    shape = first.depth.shape
    gt_mm = voronoi_depth(result.grid_uv, result.probe_set.depth_m, shape) * 1e3
    depth_lim = (float(np.percentile(gt_mm, 1)), float(np.percentile(gt_mm, 99)))
    std0, std1 = np.sqrt(first.variance) * 1e3, np.sqrt(last.variance) * 1e3
    std_lim = (0.0, float(np.nanpercentile(std0, 99.5)) or 1.0)
    given = result.grid_uv[run.given]
    fig = Figure(figsize=(10.5, 6.6))
    ax = fig.subplots(2, 3)
    panels = [
        (ax[0, 0], result.probe_set.rgb, None, None, "RGB"),
        (ax[1, 0], gt_mm, "viridis", depth_lim, f"Voronoi ground truth, {len(result.grid_uv)} probes (mm)"),
        (ax[0, 1], std0, "magma", std_lim, "ensemble std, 0 probes (mm)"),
        (ax[1, 1], first.depth * 1e3, "viridis", depth_lim, "prediction, 0 probes (mm)"),
        (ax[0, 2], std1, "magma", std_lim, f"ensemble std, {run.probes[-1]} probes (mm)"),
        (ax[1, 2], last.depth * 1e3, "viridis", depth_lim, f"prediction, {run.probes[-1]} probes (mm)"),
    ]
    h, w = shape
    for a, img, cmap, lim, title in panels:
        extent = (-0.5, w - 0.5, h - 0.5, -0.5)           # every panel in the ensemble grid's pixel units
        im = a.imshow(img, cmap=cmap, extent=extent, vmin=None if lim is None else lim[0],
                      vmax=None if lim is None else lim[1], interpolation="nearest")
        a.set_title(title, fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
        if cmap is not None:
            fig.colorbar(im, ax=a, fraction=0.046, pad=0.03)
    ax[1, 0].scatter(result.grid_uv[:, 0], result.grid_uv[:, 1], s=2, c="white", linewidths=0)
    for a in (ax[0, 2], ax[1, 2]):
        a.scatter(given[:, 0], given[:, 1], s=16, facecolors="none", edgecolors="cyan", linewidths=1.0)
    m0, m1 = run.metrics[0], run.metrics[-1]
    fig.suptitle(f"{strategy_label(strategy)}, exhaustive protocol (held-out probes): AbsRel "
                 f"{m0['abs_rel']:.3f} -> {m1['abs_rel']:.3f}, RMSE {m0['rmse'] * 1e3:.2f} -> "
                 f"{m1['rmse'] * 1e3:.2f} mm", fontsize=10)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight"))
