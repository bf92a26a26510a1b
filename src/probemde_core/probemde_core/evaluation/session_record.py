"""What a closed-loop session produced, rebuilt from its message streams (live or from a bag).

The live session monitor and ``probemde eval`` feed the same ``SessionAssembler`` with decoded
messages (numpy images by stamp, status records of probemde_core.wire.contract, probe targets), so the
metrics a bag yields are the metrics the live session printed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..wire.contract import PHASE_DONE, PlannerStatus, ScenePublisherStatus, ServerStatus, StatusRecord
from ..metrics import METRIC_KEYS, depth_metrics
from ..model.prediction import Prediction
from .results import SceneResult, StrategyRun
from .stats import summarise_runs

MAX_BUFFERED = 64          # images kept per kind while waiting for the status that names them


@dataclass
class IterationSnapshot:
    """The prediction the planner acted on after ``probes`` probes, with its ground truth."""

    probes: int
    measurements: int
    stamp_ns: int
    prediction: Prediction
    ground_truth: np.ndarray | None
    rgb: np.ndarray | None
    metrics: dict[str, float] | None


@dataclass
class SessionAssembler:
    """Pairs planner status messages with the depth/variance/gradient/ground truth of the stamp they name."""

    strategy: str = "probemde"
    images: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    pending: list[dict[str, Any]] = field(default_factory=list)
    snapshots: list[IterationSnapshot] = field(default_factory=list)
    targets: list[np.ndarray] = field(default_factory=list)
    done: bool = False
    done_reason: str = ""
    seed: int | None = None
    expect_ground_truth: bool = False       # wait for ground truth before scoring (simulated camera)
    # per image stamp, from the server's status: (its cached prediction was reused, measurements it used)
    reused: dict[int, tuple[bool, int]] = field(default_factory=dict)

    def add_image(self, kind: str, stamp_ns: int, array: np.ndarray) -> list[IterationSnapshot]:
        """kind: depth | variance | gradient | ground_truth | rgb. Returns snapshots completed by it."""
        store = self.images.setdefault(kind, {})
        store[int(stamp_ns)] = array
        while len(store) > MAX_BUFFERED:
            del store[min(store)]
        return self._resolve()

    def add_record(self, record: StatusRecord) -> list[IterationSnapshot]:
        """A decoded status (contract.decode_status): the scene's seed, or a planner status naming a prediction."""
        if isinstance(record, ScenePublisherStatus):
            self.seed = record.seed
        if isinstance(record, ServerStatus):
            self.reused[record.image_stamp_ns] = (not record.computed, record.measurements)
            while len(self.reused) > 4 * MAX_BUFFERED:
                del self.reused[min(self.reused)]
            return self._resolve()
        if not isinstance(record, PlannerStatus) or record.prediction_stamp_ns is None or record.probes is None:
            return []
        return self._add_iteration(record.strategy, record.prediction_stamp_ns, record.probes,
                                   0 if record.measurements is None else record.measurements, record.phase,
                                   float("nan") if record.u_total is None else record.u_total, record.reason or "")

    def _add_iteration(self, strategy: str, stamp: int, probes: int, measurements: int, phase: str, u_total: float,
                       reason: str) -> list[IterationSnapshot]:
        self.strategy = strategy
        if any(p["stamp"] == stamp for p in self.pending) or any(s.stamp_ns == stamp for s in self.snapshots):
            return []
        self.pending.append({"stamp": stamp, "probes": probes, "measurements": measurements, "phase": phase,
                             "u_total": u_total, "reason": reason})
        return self._resolve()

    def add_targets(self, uv: np.ndarray) -> None:
        self.targets.append(np.asarray(uv, dtype=np.int64).reshape(-1, 2))

    def _resolve(self) -> list[IterationSnapshot]:
        done = []
        for p in list(self.pending):
            parts = self._prediction_images(p["stamp"], p["measurements"])
            if parts is None:
                continue
            gt = _same_or_nearest(self.images.get("ground_truth", {}), p["stamp"])
            rgb = _same_or_nearest(self.images.get("rgb", {}), p["stamp"])
            if gt is None and self.expect_ground_truth:
                continue                          # the camera's ground truth has not arrived yet
            pred = Prediction.from_server(parts["depth"], parts["variance"], p["u_total"], parts["gradient"])
            gt_r = None if gt is None else resize_nearest(gt, pred.depth.shape)
            metrics = depth_metrics(pred.depth, gt_r) if gt_r is not None else None
            snap = IterationSnapshot(p["probes"], p["measurements"], p["stamp"], pred, gt_r, rgb, metrics)
            self.pending.remove(p)
            self.snapshots.append(snap)
            self.snapshots.sort(key=lambda s: s.probes)
            if p["phase"] == PHASE_DONE:
                self.done, self.done_reason = True, p["reason"]
            done.append(snap)
        return done


    def _prediction_images(self, stamp: int, measurements: int) -> dict[str, np.ndarray] | None:
        """depth, variance and gradient of the prediction of ``stamp``; if one of them was lost (a reader starved of
        CPU, a writer's short queue), those of a later frame the server answered with that same prediction reused."""
        kinds = ("depth", "variance", "gradient")
        for s in [stamp] + sorted(t for t in self.reused if t > stamp):
            if s != stamp and self.reused[s] != (True, measurements):
                return None                   # the server computed anew: later frames are another prediction
            parts = {k: self.images.get(k, {}).get(s) for k in kinds}
            if all(v is not None for v in parts.values()):
                return parts
        return None


def _same_or_nearest(store: dict[int, np.ndarray], stamp: int) -> np.ndarray | None:
    """The frame of ``stamp``, else the one nearest in time: the scene is static (the paper's assumption),
    so any frame of it serves when the very first one was published before this reader joined."""
    if stamp in store:
        return store[stamp]
    if not store:
        return None
    return store[min(store, key=lambda s: abs(s - stamp))]


def resize_nearest(array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resample of a (H, W) map to ``shape`` (pixel centres aligned)."""
    if array.shape == tuple(shape):
        return array
    h, w = shape
    rows = np.clip(((np.arange(h) + 0.5) * array.shape[0] / h).astype(int), 0, array.shape[0] - 1)
    cols = np.clip(((np.arange(w) + 0.5) * array.shape[1] / w).astype(int), 0, array.shape[1] - 1)
    return array[rows][:, cols]


def metrics_line(snapshot: IterationSnapshot) -> str:
    """One table row in the paper's format (SqRel and RMSE in mm), after the targets sent (probes) and the contacts
    they gave."""
    m = snapshot.metrics
    if m is None:
        return f"| {snapshot.probes:>6} | {snapshot.measurements:>8} | (no ground truth) |"
    cells = [f"{m['abs_rel']:.3f}", f"{m['sq_rel'] * 1e3:.3f}", f"{m['rmse'] * 1e3:.3f}", f"{m['log_rmse']:.3f}",
             f"{m['sc_inv']:.3f}", f"{m['delta1']:.3f}", f"{m['delta2']:.3f}", f"{m['delta3']:.3f}"]
    return (f"| {snapshot.probes:>6} | {snapshot.measurements:>8} | " + " | ".join(cells)
            + f" | {snapshot.prediction.u_total * 1e6:.3f} |")


TABLE_HEADER = ("| probes | contacts | AbsRel | SqRel [mm] | RMSE [mm] | Log RMSE | ScInv | d<1.25 | d<1.25^2 "
                "| d<1.25^3 | U_total [mm^2] |\n|" + " --- |" * 11)


def results_doc(assembler: SessionAssembler, config: dict[str, Any]) -> dict[str, Any]:
    """The benchmark's ``results`` form for the session's one strategy (docs/ARCHITECTURE.md)."""
    snaps = [s for s in assembler.snapshots if s.metrics is not None]
    rows = [[s.metrics for s in snaps]]
    results = summarise_runs(rows, [s.probes for s in snaps]) if snaps else []
    for entry, s in zip(results, snaps):
        entry["measurements"] = s.measurements
        entry["u_total"] = s.prediction.u_total
    return {"config": config, "results": {assembler.strategy: results}}


def scene_result(assembler: SessionAssembler) -> SceneResult:
    """The session as a benchmark SceneResult, so the paper's Fig. 4 code draws it."""
    snaps = assembler.snapshots
    run = StrategyRun(metrics=[s.metrics or {k: float("nan") for k in METRIC_KEYS} for s in snaps],
                      probes=[s.probes for s in snaps], pixels=list(assembler.targets),
                      predictions=[s.prediction for s in snaps])
    last = snaps[-1] if snaps else None
    # the camera image and the ground truth come on separate topics: a snapshot can be completed before its
    # image arrived, and the scene is static, so any frame received serves the figure
    rgb = None if last is None else next((s.rgb for s in reversed(snaps) if s.rgb is not None),
                                         _same_or_nearest(assembler.images.get("rgb", {}), last.stamp_ns))
    return SceneResult(seed=assembler.seed if assembler.seed is not None else -1, runs={assembler.strategy: run},
                       rgb=rgb, depth_gt=None if last is None else last.ground_truth)
