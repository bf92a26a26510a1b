"""What a benchmark run produced: per-strategy runs per scene, and their aggregation into the documented
JSON form (``results``, ``paired``, ``timing``, ``uncertainty``); the Markdown and figures are drawn from
that JSON by the report modules (benchmark_report, benchmark_figures)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.prediction import Prediction
from ..planning import uncertainty_free_names, uncertainty_guided_names
from .stats import json_clean, mean_ci95, paired_comparison, summarise_runs, timing_summary
from .uncertainty_quality import NOMINAL_LEVELS, aggregate_uncertainty

NO_SPARSE = "no_sparse"
#: The method whose paired differences against each baseline are reported.
REFERENCE = "probemde"
#: planners that decide from the ensemble's uncertainty, and the designs that look at none

__all__ = ["NO_SPARSE", "REFERENCE", "StrategyRun", "SceneResult",
           "BenchmarkResult"]


@dataclass
class StrategyRun:
    """What one strategy did on one scene."""

    metrics: list[dict] = field(default_factory=list)          # after 0, k, 2k, ... probes
    probes: list[int] = field(default_factory=list)             # attempts so far, per entry of metrics
    contacts: list[int] = field(default_factory=list)           # successful touches so far, per entry of metrics
    pixels: list[np.ndarray] = field(default_factory=list)      # targets per iteration (n, 2)
    sparse_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # what the ensemble got
    planning_s: list[float] = field(default_factory=list)
    touch_s: list[float] = field(default_factory=list)
    probing_s: list[float] = field(default_factory=list)        # simulated seconds of probing so far, per entry
                                                                # of metrics (only for a sensor that simulates time)
    failed_touches: list[int] = field(default_factory=list)      # per iteration: probes that gave no depth
    ensemble_s: list[float] = field(default_factory=list)       # share of the batched predictions
    predictions: list[Prediction] = field(default_factory=list)  # only when kept (figures)
    uncertainty: list[dict] = field(default_factory=list)      # uncertainty_metrics, per entry of metrics
    u_total: list[float] = field(default_factory=list)          # Prediction.u_total (m^2), per entry of metrics
    outcomes: dict[str, int] = field(default_factory=dict)     # probe outcome -> count, for a sensor that
                                                                # reports them (the arm: contact, unreachable, ...)
    safety_stops: dict[str, int] = field(default_factory=dict)  # of those, safety stops by what they prevented
                                                                # (the arm: 'tip' or 'body', probe.SAFETY_STOPS)
    body_press_m: list[float] = field(default_factory=list)     # per attempt, in the order probed: how far the
                                                                # real tube surface pressed into tissue (the arm)
    stop_reason: str | None = None      # 'gain' or 'epsilon' when the loop stopped before the budget
    stopped_at: int | None = None       # iterations done when it stopped (later entries repeat the last)


@dataclass
class SceneResult:
    """All strategies on one scene (arrays only kept when asked, for figures)."""

    seed: int
    runs: dict[str, StrategyRun]
    no_sparse: dict | None = None
    no_sparse_s: float | None = None
    render_s: float = 0.0
    rgb: np.ndarray | None = None
    depth_gt: np.ndarray | None = None
    no_sparse_depth: np.ndarray | None = None
    provenance: dict | None = None      # where it ran, when asked for (a run directory's rows)


@dataclass
class BenchmarkResult:
    """Scene results plus what produced them; ``to_json()`` is the documented JSON form."""

    config: dict
    strategies: list[str]
    scenes: list[SceneResult]
    wall_s: float = 0.0

    def per_scene(self, strategy: str) -> list[list[dict]]:
        if strategy == NO_SPARSE:
            return [[s.no_sparse] for s in self.scenes]
        return [s.runs[strategy].metrics for s in self.scenes]

    def probes(self, strategy: str) -> list[int]:
        """Nominal probe count of each metrics entry: iteration x per_iteration (the attempts when no target
        is re-planned; with retries, ``attempts()`` and ``contacts()`` give the means)."""
        if strategy == NO_SPARSE:
            return [0]
        if not self.scenes:
            return []
        k = self.config.get("per_iteration")
        n = len(self.scenes[0].runs[strategy].metrics)
        return [i * int(k) for i in range(n)] if k else self.scenes[0].runs[strategy].probes

    def results(self) -> dict[str, list[dict]]:
        return {s: summarise_runs(self.per_scene(s), self.probes(s)) for s in self.strategies}

    def paired(self) -> dict[str, dict]:
        """probemde vs every other strategy at the final probe count (no_sparse: its single entry)."""
        if REFERENCE not in self.strategies or not self.scenes:
            return {}
        ours = [run[-1] for run in self.per_scene(REFERENCE)]
        return {s: {"probes": self.probes(REFERENCE)[-1], "metrics": paired_comparison(
                    ours, [run[-1] for run in self.per_scene(s)])}
                for s in self.strategies if s != REFERENCE}

    def paired_uncertainty_free(self) -> dict[str, dict[str, dict]]:
        """Every uncertainty-guided planner vs every uncertainty-free design run, at the final probe count."""
        guided = [s for s in self.strategies if s in uncertainty_guided_names()]
        free = [s for s in self.strategies if s in uncertainty_free_names()]
        if not self.scenes:
            return {}
        final = {s: [run[-1] for run in self.per_scene(s)] for s in guided + free}
        return {g: {b: {"probes": self.probes(g)[-1], "metrics": paired_comparison(final[g], final[b])}
                    for b in free} for g in guided if free}

    def timing(self) -> dict:
        out: dict[str, Any] = {"wall_s": self.wall_s,
                               "render_s_per_scene": timing_summary([s.render_s for s in self.scenes])}
        per: dict[str, Any] = {}
        for name in self.strategies:
            if name == NO_SPARSE:
                times = [s.no_sparse_s for s in self.scenes if s.no_sparse_s is not None]
                per[name] = {"planning_per_iteration": timing_summary([]),
                             "ensemble_per_prediction": timing_summary(times), "wall_s": float(sum(times))}
                continue
            runs = [s.runs[name] for s in self.scenes]
            plan = [t for r in runs for t in r.planning_s]
            ens = [t for r in runs for t in r.ensemble_s[1:]]
            wall = sum(sum(r.planning_s) + sum(r.touch_s) + sum(r.ensemble_s) for r in runs)
            per[name] = {"planning_per_iteration": timing_summary(plan),
                         "ensemble_per_prediction": timing_summary(ens),
                         "touch_per_iteration": timing_summary([t for r in runs for t in r.touch_s]),
                         "wall_s": float(wall)}
        out["strategies"] = per
        firsts = [s.runs[n].ensemble_s[0] for s in self.scenes for n in list(s.runs)[:1] if s.runs[n].ensemble_s]
        out["ensemble_single_prediction"] = timing_summary(firsts)
        return out

    def attempts(self) -> dict[str, list[float]]:
        """Per strategy, mean touches attempted across scenes at each entry of ``probes``."""
        return {n: np.mean([s.runs[n].probes for s in self.scenes], axis=0).tolist() for n in self.strategies
                if n != NO_SPARSE and self.scenes}

    def contacts(self) -> dict[str, list[float]]:
        """Per strategy, mean successful touches across scenes at each entry of ``probes``."""
        return {n: np.mean([s.runs[n].contacts for s in self.scenes], axis=0).tolist() for n in self.strategies
                if n != NO_SPARSE and self.scenes}

    def probing_seconds(self) -> dict[str, dict]:
        """Per strategy whose sensor simulates time (the arm): mean and 95 % CI across scenes of the simulated
        probing seconds so far, at each entry of ``probes``."""
        out = {}
        for n in self.strategies:
            runs = [s.runs[n] for s in self.scenes] if n != NO_SPARSE else []
            if not runs or any(len(r.probing_s) != len(r.metrics) for r in runs):
                continue
            stats = [mean_ci95([r.probing_s[i] for r in runs]) for i in range(len(runs[0].probing_s))]
            out[n] = {"mean": [m for m, _ in stats], "ci95": [c for _, c in stats]}
        return out

    def stops(self) -> dict[str, dict]:
        """Per strategy that stopped before the budget on some scene (the gain or epsilon stop): how many scenes,
        and the mean iterations done there."""
        out = {}
        for n in self.strategies:
            runs = [s.runs[n] for s in self.scenes if n != NO_SPARSE and s.runs[n].stop_reason is not None]
            if runs:
                out[n] = {"scenes": len(runs), "mean_iterations": float(np.mean([r.stopped_at for r in runs])),
                          "reasons": sorted({r.stop_reason for r in runs})}
        return out

    def failed_touches(self) -> dict[str, int]:
        """Per strategy, probes that returned no depth (unreachable, no contact...): they count in the budget."""
        return {n: int(sum(sum(s.runs[n].failed_touches) for s in self.scenes)) for n in self.strategies
                if n != NO_SPARSE}

    def outcomes(self) -> dict[str, dict[str, int]]:
        """Per strategy whose sensor reports why each probe ended (the arm): probes per outcome, all scenes."""
        return self._counts("outcomes")

    def safety_stops(self) -> dict[str, dict[str, int]]:
        """Per strategy whose sensor says what its safety stops prevented (the arm): stops per kind, all scenes."""
        return self._counts("safety_stops")

    def _counts(self, attr: str) -> dict[str, dict[str, int]]:
        """A per-run count (StrategyRun.<attr>) totalled over scenes per strategy; strategies without any left out."""
        totals = {n: sum((Counter(getattr(s.runs[n], attr)) for s in self.scenes), Counter())
                  for n in self.strategies if n != NO_SPARSE}
        return {n: dict(t) for n, t in totals.items() if t}

    def body_press(self) -> dict[str, dict]:
        """Per strategy whose sensor measures its tube bodies (the arm): attempts and the deepest, 99th-percentile
        and mean press (m) of the real tube surface into tissue over every attempt of every scene."""
        out = {}
        for n in self.strategies:
            press = [p for s in self.scenes if n != NO_SPARSE for p in s.runs[n].body_press_m]
            if press:
                out[n] = {"attempts": len(press), "max_m": float(np.max(press)),
                          "p99_m": float(np.percentile(press, 99)), "mean_m": float(np.mean(press))}
        return out

    def uncertainty(self) -> dict:
        """Per planner strategy: uncertainty quality per probe count across scenes, and whether U_total fell.

        ``u_total_fell_share``: share of scenes whose U_total after the final iteration is below its 0-probe
        value; ``u_total_ratio_mean`` / ``_ci95``: final / initial U_total across scenes.
        """
        per: dict[str, Any] = {}
        for name in self.strategies:
            runs = [s.runs[name] for s in self.scenes] if name != NO_SPARSE else []
            if not runs or any(len(r.uncertainty) != len(r.metrics) for r in runs):
                continue                          # no_sparse has no U; a run without the measures is left out
            entries = []
            for i, n in enumerate(self.probes(name)):
                e = aggregate_uncertainty([r.uncertainty[i] for r in runs])
                e["mean"]["u_total"], e["ci95"]["u_total"] = mean_ci95([r.u_total[i] for r in runs])
                entries.append({"probes": int(n), **e})
            first = np.array([r.u_total[0] for r in runs], dtype=np.float64)
            final = np.array([r.u_total[-1] for r in runs], dtype=np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio_mean, ratio_ci = mean_ci95(final / first)
            per[name] = {"entries": entries, "u_total_fell_share": float(np.mean(final < first)),
                         "u_total_ratio_mean": ratio_mean, "u_total_ratio_ci95": ratio_ci}
        log = self.config.get("uncertainty") == "log_depth"
        return {"nominal_levels": list(NOMINAL_LEVELS),
                "variance": "depth^2 * U of ln depth (delta method), m^2" if log else "U, m^2",
                "u_total_units": "unitless (variance of ln depth)" if log else "m^2", "strategies": per}

    def per_scene_uncertainty(self, strategy: str) -> list[list[dict]]:
        """Per scene, per probe count: uncertainty_metrics with ``coverage`` as a list over NOMINAL_LEVELS."""
        return [[{**m, "coverage": [m["coverage"][p] for p in NOMINAL_LEVELS]} for m in s.runs[strategy].uncertainty]
                for s in self.scenes]

    def to_json(self, include_per_scene: bool = True) -> dict:
        """{"config", "results", "paired", "timing", "failed_touches", "attempts", "contacts", "outcomes",
        "safety_stops", "body_press", "probing_seconds", "uncertainty", "stops"[, "per_scene"]}; metres, seconds.
        ``per_scene`` has, per strategy, the scenes' metrics (and where measured their uncertainty, U_total, attempts,
        contacts and simulated probing seconds) after each iteration, for paired comparisons of runs (probemde
        compare), and where measured each attempt's real tube-body press (``body_press_m``)."""
        doc = {"config": self.config, "results": self.results(), "paired": self.paired(),
               "paired_uncertainty_free": self.paired_uncertainty_free(), "timing": self.timing(),
               "failed_touches": self.failed_touches(), "attempts": self.attempts(), "contacts": self.contacts(),
               "outcomes": self.outcomes(), "safety_stops": self.safety_stops(), "body_press": self.body_press(),
               "probing_seconds": self.probing_seconds(),
               "uncertainty": self.uncertainty(), "stops": self.stops()}
        if include_per_scene:
            doc["per_scene"] = {s: {"seeds": [sc.seed for sc in self.scenes], "metrics": self.per_scene(s)}
                                for s in self.strategies}
            for s in self.strategies:
                if s in doc["uncertainty"]["strategies"]:
                    doc["per_scene"][s]["uncertainty"] = self.per_scene_uncertainty(s)
                    doc["per_scene"][s]["u_total"] = [sc.runs[s].u_total for sc in self.scenes]
                if s in doc["attempts"]:
                    doc["per_scene"][s]["attempts"] = [sc.runs[s].probes for sc in self.scenes]
                    doc["per_scene"][s]["contacts"] = [sc.runs[s].contacts for sc in self.scenes]
                if s in doc["probing_seconds"]:
                    doc["per_scene"][s]["probing_s"] = [sc.runs[s].probing_s for sc in self.scenes]
                if s in doc["body_press"]:
                    doc["per_scene"][s]["body_press_m"] = [sc.runs[s].body_press_m for sc in self.scenes]
        return json_clean(doc)
