"""The paper's physical-experiment protocol (Results, "Physical Experiments"), from a bag alone.

Without dense ground truth the scene is probed exhaustively: the arm touches a regular grid of
about N (the paper: ~300) reachable points and the session bag records every contact
(``/probemde/measurements``: x, y, z in camera_optical, u, v on the camera image's pixel grid).
Each strategy is then replayed offline: the ensemble predicts with no touches, the strategy
picks ``per_iteration`` pixels, every query is *snapped* to the nearest recorded probe (in image
space, on the ensemble's pixel grid) that is not yet in the sparse set, that probe's measured
depth joins the sparse set, and after every iteration the eight metrics are taken on the recorded
probes *not* given to the model (prediction sampled at their pixels vs their measured depths).

Each strategy runs its own ``ProbingLoop`` (the loop of the live session and the benchmark) with
the probed region (pixels within 1.5 grid spacings of a recorded probe) as its allowed pixels, the
offline stand-in for the live planner's reachability mask, and ``RecordedProbes`` as its touch
sensor; the loop's rules (probed pixels, fallback outside the region) are the live ones.
"""
from __future__ import annotations

import os
import time
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..wire.bag import BagError, bag_info, decode_cdr, read_bag
from ..camera import PinholeCamera, nearest_pixel, rescale_uv
from ..wire.contract import SCENE_PUBLISHER, TOPIC_TYPES, TOPICS
from ..errors import ProbeMDEError
from ..loop.probing_loop import ProbingLoop
from ..camera_calibration import CameraCalibration, Undistorter, decode_compressed
from ..wire.messages import calibration_from_info, cloud_to_numpy, image_to_numpy, status_records
from ..metrics import depth_metrics
from ..planning import make_planner, planner_names
from ..model.prediction import Prediction
from .stats import json_clean, summarise_runs

IMAGE_TOPIC = TOPICS["image"]
#: a compressed camera's images (image_transport's topic), read where the bag has no raw ones
COMPRESSED_TOPIC = TOPICS["image_compressed"]
INFO_TOPIC = TOPICS["camera_info"]
MEASUREMENTS_TOPIC = TOPICS["measurements"]
#: the session's ensemble outputs, to tell which profile (resolution) recorded the bag
SESSION_INFO_TOPIC = TOPICS["depth_info"]
STATUS_TOPIC = TOPICS["status"]
REQUIRED = (INFO_TOPIC, MEASUREMENTS_TOPIC)          # and the camera's images, raw or compressed
EXPECTED_TYPES = {t: TOPIC_TYPES[t] for t in (*REQUIRED, IMAGE_TOPIC, COMPRESSED_TOPIC, SESSION_INFO_TOPIC,
                                               STATUS_TOPIC)}
#: a planner's region reaches this many median probe spacings beyond the recorded probes
REGION_SPACINGS = 1.5


# ----------------------------------------------------------------------------- what the bag holds

@dataclass
class ProbeSet:
    """An exhaustively probed scene: the camera image, its camera, and every recorded contact."""

    rgb: np.ndarray                       # (H, W, 3) uint8
    camera: PinholeCamera                 # of rgb
    uv: np.ndarray                        # (P, 2) contact pixels on the camera image's grid
    depth_m: np.ndarray                   # (P,) measured depth z in camera_optical, metres
    source: str = ""
    session_resolution: tuple[int, int] | None = None   # (W, H) of the recording session's ensemble
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.depth_m)

    def uv_on_grid(self, width: int, height: int) -> np.ndarray:
        """Contact pixels mapped to a (width x height) grid (pixel-centre convention of PinholeCamera.scaled)."""
        return rescale_uv(self.uv, (self.camera.width, self.camera.height), (width, height))

    def sparse_points(self, index: np.ndarray) -> np.ndarray:
        """(n, 3) (u, v, depth_m) of the given probes on the camera image's grid (what Ensemble.predict takes)."""
        i = np.asarray(index, dtype=np.int64).reshape(-1)
        return np.column_stack([self.uv[i], self.depth_m[i]]).astype(np.float64)


def _calibration_from_info(msg: Any, where: str) -> CameraCalibration:
    try:
        return calibration_from_info(msg)
    except ValueError as exc:
        raise BagError(f"bad camera info in {where}: {exc}") from None


def _camera_image(msg: Any, compressed: bool) -> np.ndarray:
    """The RGB of a recorded camera message, raw or compressed (JPEG, PNG); ValueError if it cannot be read."""
    return decode_compressed(bytes(msg.data), msg.format) if compressed else image_to_numpy(msg, ("rgb8", "bgr8"))


def load_probe_set(path: str | os.PathLike) -> ProbeSet:
    """The image, camera and recorded contacts of a bag (the last measurements and the image before them).

    BagError when the bag lacks a needed topic, records one with another type, or holds no contact.
    """
    info = bag_info(path)
    image_topic = IMAGE_TOPIC if IMAGE_TOPIC in info.topics or COMPRESSED_TOPIC not in info.topics else \
        COMPRESSED_TOPIC
    missing = [t for t in (image_topic, *REQUIRED) if t not in info.topics]
    if missing:
        raise BagError(f"bag '{path}' cannot be evaluated by the exhaustive protocol: it lacks "
                       f"{', '.join(missing)} (record the camera and the arm's measurements)")
    for topic, type_name in EXPECTED_TYPES.items():
        if topic in info.topics and info.topics[topic].type_name != type_name:
            raise BagError(f"topic {topic} in '{path}' has message type {info.topics[topic].type_name}, "
                           f"expected {type_name}")
    wanted = [t for t in (image_topic, *REQUIRED, SESSION_INFO_TOPIC, STATUS_TOPIC) if t in info.topics]
    raw: dict[str, Any] = {}
    image_before = info_before = None
    session_info = None
    seed = None
    for m in read_bag(path, wanted, info=info):
        if m.topic == MEASUREMENTS_TOPIC:
            raw["measurements"] = m
            image_before, info_before = raw.get("image"), raw.get("info")
        elif m.topic == image_topic:
            raw["image"] = m
            raw.setdefault("first_image", m)
        elif m.topic == INFO_TOPIC:
            raw["info"] = m
            raw.setdefault("first_info", m)
        elif m.topic == SESSION_INFO_TOPIC and session_info is None:
            session_info = m
        elif m.topic == STATUS_TOPIC and seed is None:
            for record in status_records(_decode(m), lambda exc: None):   # a bad status only hides the seed
                if record.node == SCENE_PUBLISHER:
                    seed = record.seed
    for key, topic in (("measurements", MEASUREMENTS_TOPIC), ("image", image_topic), ("info", INFO_TOPIC)):
        if key not in raw:
            raise BagError(f"bag '{path}' has no {topic} message")
    image_m = image_before or raw["first_image"]
    info_m = info_before or raw["first_info"]
    where = f"'{path}'"
    calibration = _calibration_from_info(_decode(info_m), where)
    camera = calibration.undistorted      # the camera targets and contacts are in (the arm driver projects with K)
    try:
        rgb = _camera_image(_decode(image_m), image_topic == COMPRESSED_TOPIC)
        cols = cloud_to_numpy(_decode(raw["measurements"]), ("x", "y", "z", "u", "v"))
    except ValueError as exc:
        raise BagError(f"bad message in {where}: {exc}") from None
    if rgb.shape[:2] != (camera.height, camera.width):
        raise BagError(f"camera image in {where} is {rgb.shape[1]}x{rgb.shape[0]} but its camera info says "
                       f"{camera.width}x{camera.height}")
    if calibration.distorted:             # as the MDE server saw it
        rgb = Undistorter(calibration)(rgb)
    uv = np.stack([cols["u"], cols["v"]], axis=1).astype(np.float64)
    z = cols["z"].astype(np.float64)
    good = np.isfinite(uv).all(axis=1) & np.isfinite(z) & (z > 0) & camera.contains(np.nan_to_num(uv, nan=-1.0))
    if not good.any():
        raise BagError(f"bag {where} holds no recorded contact inside the image (probe the scene first: "
                       "probemde session --exhaustive N)")
    session_res = None
    if session_info is not None:
        s = _decode(session_info)
        session_res = (int(s.width), int(s.height))
    return ProbeSet(rgb=rgb, camera=camera, uv=uv[good], depth_m=z[good], source=str(path),
                    session_resolution=session_res, seed=seed)


def _decode(m: Any) -> Any:
    return decode_cdr(m.type_name, m.data)


# ----------------------------------------------------------------------------- snapping and sparse metrics

def snap_to_probes(queries_uv: np.ndarray, probes_uv: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Indices (n,) of the recorded probe each query snaps to: in query order, the nearest probe not used yet.

    ``used`` (P,) marks probes already in the sparse set; a probe taken by an earlier query is not
    available to a later one. Ties: the lower probe index. ProbeMDEError if too few probes are left.
    """
    q = np.asarray(queries_uv, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(probes_uv, dtype=np.float64).reshape(-1, 2)
    taken = np.array(used, dtype=bool).reshape(-1)
    if taken.shape != (len(p),):
        raise ProbeMDEError(f"used mask has {taken.size} entries for {len(p)} probes")
    if len(q) > int((~taken).sum()):
        raise ProbeMDEError(f"{len(q)} queries but only {int((~taken).sum())} recorded probes are left unused")
    out = np.empty(len(q), dtype=np.int64)
    for i, (u, v) in enumerate(q):                   # n queries (5 per iteration), each vectorised over probes
        d2 = (p[:, 0] - u) ** 2 + (p[:, 1] - v) ** 2
        d2[taken] = np.inf
        out[i] = int(np.argmin(d2))
        taken[out[i]] = True
    return out


def held_out_metrics(pred_depth: np.ndarray, probes_uv: np.ndarray, depth_m: np.ndarray,
                     held_out: np.ndarray) -> dict[str, float]:
    """The eight metrics of ``pred_depth`` (H, W) at the held-out probes' pixels against their measured depths."""
    h, w = np.shape(pred_depth)
    rows, cols = nearest_pixel(probes_uv, w, h)
    pred = np.asarray(pred_depth, dtype=np.float64)[rows, cols]
    return depth_metrics(pred, np.asarray(depth_m, dtype=np.float64), mask=np.asarray(held_out, dtype=bool))


def probe_spacing(probes_uv: np.ndarray) -> float:
    """Median distance from a probe to its nearest neighbour (pixels); 1 with fewer than two probes."""
    p = np.asarray(probes_uv, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 1.0
    d, _ = cKDTree(p).query(p, k=2)
    return float(max(np.median(d[:, 1]), 1e-6))


def probed_region(probes_uv: np.ndarray, shape: tuple[int, int], radius_px: float | None = None) -> np.ndarray:
    """(H, W) pixels within ``radius_px`` (default 1.5 median probe spacings, at least 1 px) of a recorded probe."""
    h, w = shape
    r = max(1.0, REGION_SPACINGS * probe_spacing(probes_uv)) if radius_px is None else float(radius_px)
    v, u = np.mgrid[0:h, 0:w]
    d, _ = cKDTree(np.asarray(probes_uv, dtype=np.float64).reshape(-1, 2)).query(
        np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
    return (d <= r).reshape(h, w)


def voronoi_depth(probes_uv: np.ndarray, depth_m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 map whose every pixel holds the depth of its nearest recorded probe (the paper's Fig. 5 GT)."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    _, idx = cKDTree(np.asarray(probes_uv, dtype=np.float64).reshape(-1, 2)).query(
        np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
    return np.asarray(depth_m, dtype=np.float32)[idx].reshape(h, w)


# ----------------------------------------------------------------------------- the offline replay

@dataclass
class ExhaustiveRun:
    """One strategy replayed on the recorded probes."""

    probes: list[int] = field(default_factory=list)             # 0, k, 2k, ...
    metrics: list[dict] = field(default_factory=list)           # on the held-out probes, per probe count
    held_out: list[int] = field(default_factory=list)           # how many probes were evaluated
    queries: list[np.ndarray] = field(default_factory=list)     # (k, 2) pixels the planner asked for
    chosen: list[np.ndarray] = field(default_factory=list)      # (k,) recorded probe indices they snapped to
    snap_distance_px: list[np.ndarray] = field(default_factory=list)
    planning_s: list[float] = field(default_factory=list)
    predictions: list[Prediction] = field(default_factory=list)  # kept only when asked (figures)

    @property
    def given(self) -> np.ndarray:
        """Every probe index given to the model, in the order given."""
        return np.concatenate(self.chosen) if self.chosen else np.zeros(0, dtype=np.int64)


@dataclass
class ExhaustiveResult:
    """All strategies replayed on one probe set; ``to_json()`` is the benchmark ``results`` form."""

    config: dict
    probe_set: ProbeSet
    grid_uv: np.ndarray                                          # probes on the ensemble grid
    runs: dict[str, ExhaustiveRun]

    def results(self) -> dict[str, list[dict]]:
        out = {}
        for name, run in self.runs.items():
            entries = summarise_runs([run.metrics], run.probes)
            for e, n in zip(entries, run.held_out):
                e["held_out"] = int(n)
            out[name] = entries
        return out

    def to_json(self) -> dict:
        """{"config", "results", "runs", "recorded_probes"}; depths in metres, ci95 null (one scene)."""
        ps = self.probe_set
        runs = {n: {"queries_uv": [q.tolist() for q in r.queries], "probe_indices": [c.tolist() for c in r.chosen],
                    "snap_distance_px": [d.tolist() for d in r.snap_distance_px],
                    "planning_ms": [t * 1e3 for t in r.planning_s]} for n, r in self.runs.items()}
        doc = {"config": self.config, "results": self.results(), "runs": runs,
               "recorded_probes": {"uv": ps.uv.tolist(), "uv_on_grid": self.grid_uv.tolist(),
                                   "depth_m": ps.depth_m.tolist()}}
        return json_clean(doc)


def resolve_exhaustive_strategies(names: Iterable[str]) -> list[str]:
    """Check strategy names (the five planners; Table II has no no-sparse row) in the paper's order."""
    names = list(dict.fromkeys(n.strip() for n in names if n.strip()))
    if not names:
        raise ProbeMDEError("no strategy to replay (give some of " + ", ".join(planner_names()) + ")")
    for n in names:
        if n == "no_sparse":
            raise ProbeMDEError("no_sparse is not part of the exhaustive protocol (the paper's Table II has no "
                                "such row); choose among " + ", ".join(planner_names()))
        if n not in planner_names():
            raise ProbeMDEError(f"unknown strategy '{n}' (expected some of {', '.join(planner_names())})")
    return [n for n in planner_names() if n in names]


def check_profile(ensemble_resolution: tuple[int, int], probe_set: ProbeSet) -> None:
    """BagError if the bag's session ran an ensemble of another resolution (another profile) than the given one."""
    rec = probe_set.session_resolution
    w, h = (int(x) for x in ensemble_resolution)
    if rec is not None and tuple(rec) != (w, h):
        raise BagError(f"bag '{probe_set.source}' was recorded with an ensemble at {rec[0]}x{rec[1]}, but the "
                       f"given ensemble works at {w}x{h} (another profile); pass the weights of the profile "
                       "that recorded it with --weights")


class RecordedProbes:
    """The offline touch sensor: each query pixel snaps to the nearest recorded probe not yet used.

    Returns the snapped probes' (u, v, depth_m) on the camera image's grid (what the ensemble is given)
    and logs queries, probe indices and snap distances into ``run``.
    """

    def __init__(self, probe_set: ProbeSet, grid_uv: np.ndarray, run: ExhaustiveRun):
        self.probe_set, self.grid_uv, self.run = probe_set, grid_uv, run
        self.used = np.zeros(len(probe_set), dtype=bool)

    def __call__(self, pixels: np.ndarray) -> np.ndarray:
        idx = snap_to_probes(pixels, self.grid_uv, self.used)
        self.used[idx] = True
        self.run.queries.append(pixels)
        self.run.chosen.append(idx)
        self.run.snap_distance_px.append(np.hypot(*(self.grid_uv[idx] - pixels).T))
        return self.probe_set.sparse_points(idx)


def _rng(seed: int, strategy: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(strategy.encode())])


def run_exhaustive(ensemble: Any, probe_set: ProbeSet, strategies: Sequence[str], iterations: int = 5,
                   per_iteration: int = 5, seed: int = 0, planner_config: dict[str, dict] | None = None,
                   keep_predictions: Iterable[str] = (), progress: Callable[[Iterable], Iterable] | None = None,
                   extra_config: dict | None = None) -> ExhaustiveResult:
    """Replay every strategy on the recorded probes (module docstring); deterministic given ``seed``."""
    names = resolve_exhaustive_strategies(strategies)
    iterations, per_iteration = int(iterations), int(per_iteration)
    if iterations < 0 or per_iteration <= 0:
        raise ProbeMDEError(f"need iterations >= 0 and per_iteration >= 1, got {iterations} and {per_iteration}")
    check_profile(ensemble.resolution, probe_set)
    budget = iterations * per_iteration
    n_probes = len(probe_set)
    if n_probes <= budget:
        raise ProbeMDEError(f"bag '{probe_set.source}' holds {n_probes} recorded contacts; {iterations} x "
                            f"{per_iteration} = {budget} given to the model leaves none to evaluate on (probe more "
                            "points, e.g. probemde session --exhaustive 300, or use fewer iterations)")
    planner_config = dict(planner_config or {})
    planners = {n: make_planner(n, **planner_config.get(n, {})) for n in names}
    for planner in (p for p in planners.values() if p.predicts_itself):
        planner.bind(ensemble)               # planners that predict (lookahead) plan with the replayed ensemble
    keep = set(keep_predictions)
    t_start = time.perf_counter()
    w, h = ensemble.resolution
    grid_uv = probe_set.uv_on_grid(w, h)
    region = probed_region(grid_uv, (h, w))
    first = ensemble.predict(probe_set.rgb, np.zeros((0, 3)), gradient=iterations > 0)
    m0 = held_out_metrics(first.depth, grid_uv, probe_set.depth_m, np.ones(n_probes, dtype=bool))
    runs, current = {}, {}
    for n in names:
        runs[n] = ExhaustiveRun(probes=[0], metrics=[m0], held_out=[n_probes],
                                predictions=[first] if n in keep else [])
        current[n] = first
    loops, touchers = {}, {}
    for n in names:
        touchers[n] = RecordedProbes(probe_set, grid_uv, runs[n])
        loops[n] = ProbingLoop(planners[n], (h, w), _rng(seed, n), iterations=iterations,
                               per_iteration=per_iteration, allowed=region,
                               image_size=(probe_set.camera.width, probe_set.camera.height))
    steps = range(1, iterations + 1)
    for it in (progress(steps) if progress is not None else steps):
        for n in names:
            run, loop = runs[n], loops[n]
            t0 = time.perf_counter()
            px = loop.next_targets(current[n])
            run.planning_s.append(time.perf_counter() - t0)
            loop.record(touchers[n](px))
            run.probes.append(loop.attempts)
        preds = ensemble.predict_batch([probe_set.rgb] * len(names), [loops[n].sparse_points for n in names],
                                       gradient=it < iterations)
        for n, p in zip(names, preds):
            run, used = runs[n], touchers[n].used
            run.metrics.append(held_out_metrics(p.depth, grid_uv, probe_set.depth_m, ~used))
            run.held_out.append(int((~used).sum()))
            if n in keep:
                run.predictions.append(p)
            current[n] = p
    config = {"protocol": "exhaustive", "bag": probe_set.source, "scene_seed": probe_set.seed,
              "generator_seed": int(seed), "strategies": names, "iterations": iterations,
              "per_iteration": per_iteration, "resolution": [int(w), int(h)],
              "camera_resolution": [probe_set.camera.width, probe_set.camera.height],
              "recorded_probes": n_probes, "probe_spacing_px": probe_spacing(grid_uv),
              "planner_region_px": int(region.sum()), "wall_s": time.perf_counter() - t_start,
              **(extra_config or {})}
    return ExhaustiveResult(config=config, probe_set=probe_set, grid_uv=grid_uv, runs=runs)
