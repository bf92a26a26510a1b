"""What a benchmark run produced: per-strategy runs per scene, and their aggregation into the documented
JSON form (``results``, ``paired``, ``timing``); the Markdown and figures are drawn from that JSON by the
report modules (benchmark_report, benchmark_figures)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .prediction import Prediction
from .stats import json_clean, paired_comparison, summarise_runs, timing_summary

NO_SPARSE = "no_sparse"
#: The method whose paired differences against each baseline are reported.
REFERENCE = "probemde"

__all__ = ["NO_SPARSE", "REFERENCE", "StrategyRun", "SceneResult", "BenchmarkResult"]


@dataclass
class StrategyRun:
    """What one strategy did on one scene."""

    metrics: list[dict] = field(default_factory=list)          # after 0, k, 2k, ... probes
    probes: list[int] = field(default_factory=list)             # attempts so far, per entry of metrics
    pixels: list[np.ndarray] = field(default_factory=list)      # targets per iteration (n, 2)
    sparse_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # what the ensemble got
    planning_s: list[float] = field(default_factory=list)
    touch_s: list[float] = field(default_factory=list)
    failed_touches: list[int] = field(default_factory=list)      # per iteration: probes that gave no depth
    ensemble_s: list[float] = field(default_factory=list)       # share of the batched predictions
    predictions: list[Prediction] = field(default_factory=list)  # only when kept (figures)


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
        if strategy == NO_SPARSE:
            return [0]
        return self.scenes[0].runs[strategy].probes if self.scenes else []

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
        firsts = [s.runs[n].ensemble_s[0] for s in self.scenes for n in list(s.runs)[:1]]
        out["ensemble_single_prediction"] = timing_summary(firsts)
        return out

    def failed_touches(self) -> dict[str, int]:
        """Per strategy, probes that returned no depth (unreachable, no contact...): they count in the budget."""
        return {n: int(sum(sum(s.runs[n].failed_touches) for s in self.scenes)) for n in self.strategies
                if n != NO_SPARSE}

    def to_json(self, include_per_scene: bool = True) -> dict:
        """{"config", "results", "paired", "timing"[, "per_scene"]}; depths in metres."""
        doc = {"config": self.config, "results": self.results(), "paired": self.paired(), "timing": self.timing(),
               "failed_touches": self.failed_touches()}
        if include_per_scene:
            doc["per_scene"] = {s: {"seeds": [sc.seed for sc in self.scenes], "metrics": self.per_scene(s)}
                                for s in self.strategies}
        return json_clean(doc)
