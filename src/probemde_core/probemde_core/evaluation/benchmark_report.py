"""Markdown tables of a benchmark JSON document, in the paper's Table I format (RMSE, SqRel in mm)."""
from __future__ import annotations

import math
from typing import Any

from ..metrics import HIGHER_IS_BETTER, METRIC_KEYS
from ..planning import planner_label
from .uncertainty_quality import COVERAGE_68_NOMINAL, COVERAGE_95_NOMINAL

HEADERS = {"abs_rel": "AbsRel", "sq_rel": "SqRel (mm)", "rmse": "RMSE (mm)", "log_rmse": "Log RMSE",
           "sc_inv": "ScInv", "delta1": "δ<1.25", "delta2": "δ<1.25²", "delta3": "δ<1.25³"}
#: JSON holds metres; the tables show these metrics in millimetres.
MM_METRICS = {"sq_rel": 1e3, "rmse": 1e3}
LOWER_IS_BETTER = {k: not HIGHER_IS_BETTER[k] for k in METRIC_KEYS}
#: the RGB-only baseline's row (the planners' labels are their own: planning.planner_label)
NO_SPARSE_LABEL = "No Sparse Ground-Truth"


def strategy_label(strategy: str) -> str:
    """A strategy's name in reports: the RGB-only baseline's, a planner's own label, else the name itself."""
    return NO_SPARSE_LABEL if strategy == "no_sparse" else planner_label(strategy)


def _scale(key: str, value: float | None) -> float | None:
    return None if value is None else value * MM_METRICS.get(key, 1.0)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _pm(mean: float | None, half: float | None, digits: int = 3) -> str:
    return _fmt(mean, digits) + ("" if half is None else f" ± {_fmt(half, digits)}")


def _p(value: float | None) -> str:
    if value is None:
        return "–"
    return "<0.001" if value < 1e-3 else f"{value:.3f}"


def final_table(doc: dict[str, Any]) -> str:
    """Table I: one row per strategy at its final probe count; mean ± 95 % CI; best mean in bold."""
    results = doc["results"]
    rows = {s: entries[-1] for s, entries in results.items() if entries}
    best = {}
    for k in METRIC_KEYS:
        vals = {s: _scale(k, e["mean"][k]) for s, e in rows.items() if e["mean"][k] is not None}
        if vals:
            pick = min if LOWER_IS_BETTER[k] else max
            target = pick(vals.values())
            best[k] = {s for s, v in vals.items() if round(v, 3) == round(target, 3)}
    lines = ["| Method | " + " | ".join(HEADERS[k] for k in METRIC_KEYS) + " |",
             "|---|" + "---:|" * len(METRIC_KEYS)]
    for s, e in rows.items():
        cells = []
        for k in METRIC_KEYS:
            cell = _pm(_scale(k, e["mean"][k]), _scale(k, e["ci95"][k]))
            if s in best.get(k, ()):
                m = _fmt(_scale(k, e["mean"][k]))
                cell = cell.replace(m, f"**{m}**", 1)
            cells.append(cell)
        label = strategy_label(s) + ("" if s == "no_sparse" else f" ({e['probes']} probes)")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_probe_table(doc: dict[str, Any], key: str) -> str:
    """One metric (mean ± CI) per strategy and probe count."""
    results = {s: e for s, e in doc["results"].items() if s != "no_sparse" and e}
    if not results:
        return ""
    probes = [e["probes"] for e in next(iter(results.values()))]
    lines = [f"| {HEADERS[key]} | " + " | ".join(f"{p} probes" for p in probes) + " |",
             "|---|" + "---:|" * len(probes)]
    for s, entries in results.items():
        lines.append(f"| {strategy_label(s)} | " + " | ".join(
            _pm(_scale(key, e["mean"][key]), _scale(key, e["ci95"][key])) for e in entries) + " |")
    return "\n".join(lines)


def paired_table(doc: dict[str, Any]) -> str:
    """ProbeMDE minus each baseline, per metric: mean difference ± 95 % CI and paired t-test p."""
    paired = doc.get("paired") or {}
    if not paired:
        return ""
    lines = ["| ProbeMDE − baseline | " + " | ".join(HEADERS[k] for k in METRIC_KEYS) + " |",
             "|---|" + "---:|" * len(METRIC_KEYS)]
    for s, entry in paired.items():
        cells = []
        for k in METRIC_KEYS:
            c = entry["metrics"][k]
            mark = "" if c["reference_better"] is None else (" ✓" if c["reference_better"] else " ✗")
            cells.append(f"{_pm(_scale(k, c['mean_difference']), _scale(k, c['ci95']))} (p {_p(c['p_ttest'])}){mark}")
        lines.append(f"| vs {strategy_label(s)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def guided_vs_free_table(doc: dict[str, Any]) -> str:
    """Each uncertainty-guided planner minus each uncertainty-free design: AbsRel and RMSE (mm) with paired p."""
    paired = doc.get("paired_uncertainty_free") or {}
    if not paired:
        return ""
    free = list(next(iter(paired.values())))
    lines = ["| planner − design | " + " | ".join(f"AbsRel vs {strategy_label(b)} | RMSE (mm) vs {strategy_label(b)}"
                                                  for b in free) + " |",
             "|---|" + "---:|" * (2 * len(free))]
    for g, per in paired.items():
        cells = []
        for b in free:
            for k in ("abs_rel", "rmse"):
                c = per[b]["metrics"][k]
                rel = ""
                base = ((doc.get("results") or {}).get(b) or [{}])[-1].get("mean", {}).get(k)
                if base and c["mean_difference"] is not None:
                    rel = f", {100 * c['mean_difference'] / base:+.1f} %"
                cells.append(f"{_pm(_scale(k, c['mean_difference']), _scale(k, c['ci95']))} (p {_p(c['p_ttest'])}"
                             f"{rel})")
        lines.append(f"| {strategy_label(g)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timing_table(doc: dict[str, Any]) -> str:
    t = doc.get("timing") or {}
    per = t.get("strategies") or {}
    lines = ["| Strategy | planning per iteration, median (p95) ms | ensemble per prediction, median ms | wall s |",
             "|---|---:|---:|---:|"]
    for s, v in per.items():
        plan = v["planning_per_iteration"]
        ens = v["ensemble_per_prediction"]
        lines.append(f"| {strategy_label(s)} | {_fmt(plan['median_ms'], 2)} ({_fmt(plan['p95_ms'], 2)}) | "
                     f"{_fmt(ens['median_ms'], 1)} | {_fmt(v['wall_s'], 1)} |")
    failed = doc.get("failed_touches") or {}
    if any(failed.values()):
        lines.append("\nProbes that returned no depth (counted as attempts): " +
                     ", ".join(f"{strategy_label(k)} {v}" for k, v in failed.items()))
        attempts, contacts = doc.get("attempts") or {}, doc.get("contacts") or {}
        if attempts and contacts:
            lines.append("\nAttempts / contacts per scene at the end (mean): " + ", ".join(
                f"{strategy_label(k)} {attempts[k][-1]:.1f} / {contacts[k][-1]:.1f}" for k in attempts if k in contacts))
    outcomes, stops = doc.get("outcomes") or {}, doc.get("safety_stops") or {}
    if outcomes:
        def ended(strategy: str, outcome: str, count: int) -> str:
            kinds = stops.get(strategy, {}) if outcome == "safety_stop" else {}
            return f"{outcome} {count}" + (" (" + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) + ")"
                                           if kinds else "")
        lines.append("\nHow the probes ended (all scenes; a safety stop prevented a tip or a tube body from pressing "
                     "past its limit): " + "; ".join(f"{strategy_label(k)} " + ", ".join(
                         ended(k, o, c) for o, c in sorted(v.items())) for k, v in outcomes.items()))
    single = (t.get("ensemble_single_prediction") or {}).get("median_ms")
    if single is not None:
        lines.append(f"\nOne unbatched ensemble prediction with its gradient (the 0-probe one): median "
                     f"{single:.1f} ms; predictions after each iteration run batched over strategies, and the "
                     "table shows each one's share of the batch.")
    return "\n".join(lines)


def probing_cost_table(doc: dict[str, Any]) -> str:
    """For a sensor that simulates its time (the arm): attempts, contacts, simulated seconds and the AbsRel gained
    per simulated minute of probing, per strategy at the end of the session."""
    seconds = doc.get("probing_seconds") or {}
    attempts, contacts, results = doc.get("attempts") or {}, doc.get("contacts") or {}, doc.get("results") or {}
    if not seconds:
        return ""
    lines = ["| Strategy | attempts | contacts | simulated probing s | AbsRel 0 → end | AbsRel gained per minute |",
             "|---|---:|---:|---:|---:|---:|"]
    for k, v in seconds.items():
        runs = results.get(k) or []
        if not runs or k not in attempts:
            continue
        a0, a1, sec = runs[0]["mean"]["abs_rel"], runs[-1]["mean"]["abs_rel"], v["mean"][-1]
        rate = _fmt(60.0 * (a0 - a1) / sec, 4) if sec else "–"
        lines.append(f"| {strategy_label(k)} | {attempts[k][-1]:.1f} | {contacts[k][-1]:.1f} | "
                     f"{_pm(sec, v['ci95'][-1], 1)} | {a0:.3f} → {a1:.3f} | {rate} |")
    stops = doc.get("stops") or {}
    if stops:
        lines += ["", "Stopped before the budget: " + "; ".join(
            f"{strategy_label(k)} on {v['scenes']} scene(s), after {v['mean_iterations']:.1f} iterations on average "
            f"({', '.join(v['reasons'])})" for k, v in stops.items()) + "."]
    return "\n".join(lines)


def _uq_row(label: str, e: dict, fell: str, ratio: str) -> str:
    m, c = e["mean"], e["ci95"]
    cov = [_pm(None if m[k] is None else 100 * m[k], None if c[k] is None else 100 * c[k], 1)
           for k in ("coverage_68", "coverage_95")]
    return (f"| {label} | {e['probes']} | {_pm(m['spearman_std_abs_error'], c['spearman_std_abs_error'])} | "
            f"{_pm(m['nll_gaussian'], c['nll_gaussian'], 2)} | {cov[0]} | {cov[1]} | {fell} | {ratio} |")


def uncertainty_table(doc: dict[str, Any]) -> str:
    """Uncertainty quality at 0 and final probes per strategy: Spearman, NLL, coverage, whether U_total fell."""
    per = {s: v for s, v in (((doc.get("uncertainty") or {}).get("strategies")) or {}).items() if v["entries"]}
    if not per:
        return ""
    lines = ["| Strategy | probes | Spearman ρ(std, abs. error) | NLL (nats) "
             f"| within 1 std, % (nominal {100 * COVERAGE_68_NOMINAL:.1f}) "
             f"| within 1.96 std, % (nominal {100 * COVERAGE_95_NOMINAL:.0f}) "
             "| U_total fell, % of scenes | U_total final / 0 probes |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    firsts = [v["entries"][0] for v in per.values()]
    shared = all(f == firsts[0] for f in firsts)           # the strategies share the 0-probe prediction
    if shared:
        lines.append(_uq_row("all strategies", firsts[0], "", ""))
    for s, v in per.items():
        if not shared:
            lines.append(_uq_row(strategy_label(s), v["entries"][0], "", ""))
        lines.append(_uq_row(strategy_label(s), v["entries"][-1], _fmt(100 * v["u_total_fell_share"], 0),
                             _pm(v["u_total_ratio_mean"], v["u_total_ratio_ci95"])))
    return "\n".join(lines)


def _correction_text(config: dict[str, Any]) -> str:
    """The ensemble's touch correction as the report's first line names it ('' without one)."""
    tc = config.get("touch_correction")
    if not tc:
        return ""
    return (f", the ensemble's touch correction σ {tc['sigma_px']:g} px, prior {tc['prior_touches']:g} touch"
            + (", clusters counted once" if tc.get("clusters_count_once") else "")
            + (f", edge-aware at {tc['sigma_log_depth']:g} in ln depth" if tc.get("sigma_log_depth") else ""))


def markdown_report(doc: dict[str, Any]) -> str:
    """The whole report: Table I, AbsRel / RMSE per probe count, the paired comparison, uncertainty quality, timings."""
    c = doc["config"]
    seeds = c.get("seeds")
    seed_text = f"{seeds[0]}:{seeds[1]}" if isinstance(seeds, list) and len(seeds) == 2 else str(seeds)
    total = c.get("iterations", 0) * c.get("per_iteration", 0)
    parts = [
        f"Simulated benchmark over {c.get('scenes')} {c.get('split') or 'unchecked'} scenes (seeds {seed_text}) at "
        f"{c['resolution'][0]}x{c['resolution'][1]}: {c.get('iterations')} iterations x {c.get('per_iteration')} "
        f"probes ({total} in the end), touched depth = {c.get('touch')}{_correction_text(c)}. Mean ± 95 % "
        "confidence half-width "
        "(Student t) across scenes. **SqRel and RMSE in millimetres**; the other errors are unitless. "
        "Lower is better except for δ. Best mean per column in bold.",
        "", final_table(doc), "",
        "AbsRel by number of probes:", "", per_probe_table(doc, "abs_rel"), "",
        "RMSE (mm) by number of probes:", "", per_probe_table(doc, "rmse"),
    ]
    paired = paired_table(doc)
    if paired:
        parts += ["", f"Paired comparison at {total} probes: per-scene ProbeMDE minus baseline (negative is better "
                  "for errors, positive for δ); ✓ = ProbeMDE better on average, p = paired t-test "
                  "(the JSON also has Wilcoxon).", "", paired]
    versus = guided_vs_free_table(doc)
    if versus:
        parts += ["", f"Uncertainty-guided planners against the uncertainty-free designs at {total} probes: per-scene "
                  "difference (negative = the guided planner is better), ± 95 % CI, paired t-test p, and the "
                  "difference relative to the design's mean.", "", versus]
    uq = uncertainty_table(doc)
    if uq:
        log = (doc.get("config") or {}).get("uncertainty") == "log_depth"
        parts += ["", "Uncertainty quality: does the ensemble's std sqrt(U) track the actual error |depth − gt| "
                  "over valid pixels? Spearman rank correlation (1 = U ranks the errors perfectly), mean Gaussian "
                  "negative log-likelihood of gt under N(depth, U) (nats per pixel, metres; lower is better), and "
                  "the share of pixels whose error lies within 1 and 1.96 std (a calibrated U matches the nominal "
                  "share; below it, U is overconfident). Mean ± 95 % CI across scenes; the U_total columns compare "
                  "the final iteration with 0 probes, per scene."
                  + (" U here is depth² × the variance of ln depth (delta method)." if log else ""), "", uq]
    cost = probing_cost_table(doc)
    if cost:
        parts += ["", "Probing cost: attempts and successful contacts per scene, the simulated seconds the arm "
                  "spent (tracing, approach, retraction and tube rotation, failed probes included; mean ± 95 % CI), "
                  "and the AbsRel reduction per simulated minute.", "", cost]
    config = doc.get("config", {})
    jobs, engine = config.get("jobs"), config.get("engine", "local")
    at_once = f"{jobs} scenes at a time" if jobs else "one scene per CPU of the cluster"
    parts += ["", f"Timing ({at_once}{' on Ray' if engine == 'ray' else ''}, one process and torch thread each):"
              if jobs or engine != "local" else "Timing:", "", timing_table(doc), ""]
    return "\n".join(parts)
