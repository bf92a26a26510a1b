"""The simulated benchmark end to end on 2 tiny test scenes with a small randomly initialised ensemble.

`probemde benchmark` (the CLI over the same ensemble) is tested in tests/cli/test_cli_benchmark.py."""
import dataclasses
import json
import math
import sys
from statistics import NormalDist

import numpy as np
import pytest
from scipy.stats import rankdata

from probemde_core.evaluation import benchmark as bm
from probemde_core.evaluation.benchmark_report import markdown_report
from probemde_core.config import split_seed_ranges
from probemde_core.model.ensemble import Ensemble, load_rgb_only
from probemde_core.errors import ProbeMDEError
from probemde_core.metrics import METRIC_KEYS, depth_metrics
from probemde_core.planning import planner_names
from probemde_core.model.sparse import encode_depth, sparse_map
from probemde_core.evaluation.stats import mean_ci95, paired_comparison
from probemde_core.evaluation.uncertainty_quality import NOMINAL_LEVELS, UNCERTAINTY_KEYS
from probemde_core.sensing.ground_truth import GroundTruthSensor, ground_truth_touch

from helpers import assert_figure, tiny_ensemble

RES = (32, 32)
TEST_LO = split_seed_ranges()["test"][0]
SEEDS = [TEST_LO, TEST_LO + 1]


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("ens"), RES)


@pytest.fixture(scope="module")
def frames():
    return {s: GroundTruthSensor().render(s, *RES) for s in SEEDS}


class CachedWorld(GroundTruthSensor):
    """Ground-truth touches on frames rendered once per module; ``touch`` swaps in another sensor."""

    def __init__(self, frames, touch=None):
        self.frames, self.touch = frames, touch
        if touch is not None:
            self.name = touch.__name__

    def render(self, seed, width, height):
        return self.frames[seed]

    def toucher(self, frame, strategy):
        if self.touch is None:
            return super().toucher(frame, strategy)
        return lambda pixels: self.touch(frame, pixels)


class RecordingEnsemble(Ensemble):
    """The real ensemble, also recording every sparse set it was given."""

    calls: list

    def predict_batch(self, rgbs, sparse_points, gradient=True):
        if sys._getframe(1).f_globals["__name__"] != "probemde_core.planning.lookahead":   # the planner's own look-ahead
            self.calls.append([np.array(p, dtype=np.float64).reshape(-1, 3) for p in sparse_points])
        return super().predict_batch(rgbs, sparse_points, gradient=gradient)


@pytest.fixture(scope="module")
def result(weights, frames):
    ens = RecordingEnsemble.load(weights)
    ens.calls = []
    res = bm.run_benchmark(ens, SEEDS, iterations=3, per_iteration=4, rgb_only=load_rgb_only(weights),
                           world=CachedWorld(frames), keep_arrays_for=[SEEDS[0]])
    return res, ens


def test_json_structure_and_probe_counts(result):
    res, ens = result
    doc = json.loads(json.dumps(res.to_json(), allow_nan=False))  # strict JSON
    assert set(doc) >= {"config", "results", "paired", "timing"}
    assert list(doc["results"]) == list(bm.strategy_names())
    assert doc["config"]["seeds"] == [SEEDS[0], SEEDS[-1] + 1] and doc["config"]["split"] == "test"
    assert doc["config"]["units"] == "metres"
    assert doc["config"]["precision"] == ens.precision in ("fp32", "bf16")   # what 'auto' resolved to here
    assert doc["config"]["touch_correction"] == ens.touch_correction          # the index's, or None
    assert len(doc["results"]["no_sparse"]) == 1 and doc["results"]["no_sparse"][0]["probes"] == 0
    for name in planner_names():
        entries = doc["results"][name]
        assert [e["probes"] for e in entries] == [0, 4, 8, 12]
        for e in entries:
            assert set(e["mean"]) == set(METRIC_KEYS) == set(e["ci95"])
            assert e["scenes"] == 2
            assert 0 < e["mean"]["rmse"] < 1.0  # metres, not millimetres
    # every strategy starts from the same 0-probe prediction
    first = {doc["results"][n][0]["mean"]["abs_rel"] for n in planner_names()}
    assert len(first) == 1
    assert set(doc["paired"]) == set(bm.strategy_names()) - {"probemde"}
    c = doc["paired"]["random"]["metrics"]["rmse"]
    assert set(c) >= {"mean_difference", "ci95", "p_ttest", "p_wilcoxon", "reference_better"}
    assert doc["paired"]["random"]["probes"] == 12
    t = doc["timing"]["strategies"]["probemde"]
    assert t["planning_per_iteration"]["count"] == 2 * 3 and t["planning_per_iteration"]["median_ms"] > 0
    assert len(doc["per_scene"]["probemde"]["metrics"]) == 2


def test_mean_and_ci_match_per_scene_metrics(result):
    res, _ = result
    doc = res.to_json()
    vals = [run[-1]["abs_rel"] for run in doc["per_scene"]["greedy_gradient"]["metrics"]]
    e = doc["results"]["greedy_gradient"][-1]
    assert e["mean"]["abs_rel"] == pytest.approx(np.mean(vals))
    half = 12.706204736 * np.std(vals, ddof=1) / math.sqrt(2)  # t(0.975, 1 dof)
    assert e["ci95"]["abs_rel"] == pytest.approx(half, rel=1e-6)


def test_touched_pixels_get_exactly_their_ground_truth(result, frames, weights):
    res, ens = result
    names = [n for n in bm.strategy_names() if n != "no_sparse"]
    for scene in res.scenes:
        gt = frames[scene.seed].depth
        for n in names:
            run = scene.runs[n]
            px = np.concatenate(run.pixels)
            assert len(px) == 12 and len({tuple(p) for p in px.tolist()}) == 12
            assert np.isfinite(gt[px[:, 1], px[:, 0]]).all()
            np.testing.assert_array_equal(run.sparse_points[:, :2], px)
            np.testing.assert_array_equal(run.sparse_points[:, 2], gt[px[:, 1], px[:, 0]].astype(np.float64))
            # ... and that is what the network sees in S (encoded depth at those pixels, -1 elsewhere)
            s = sparse_map(run.sparse_points, *RES, ens.encoding)
            expected = encode_depth(gt[px[:, 1], px[:, 0]].astype(np.float64), ens.encoding).astype(np.float32)
            np.testing.assert_array_equal(s[px[:, 1], px[:, 0]], expected)
            assert (s == -1).sum() == RES[0] * RES[1] - 12
    # per scene: one 0-probe prediction, then one batch per iteration with every strategy's growing set
    assert len(ens.calls) == 2 * (1 + 3)
    assert [len(p) for p in ens.calls[0]] == [0]
    for it, call in enumerate(ens.calls[1:4], start=1):
        assert [len(p) for p in call] == [4 * it] * len(names)
        np.testing.assert_array_equal(call[names.index("probemde")],
                                      res.scenes[0].runs["probemde"].sparse_points[:4 * it])


def test_metrics_are_of_the_kept_predictions(result, frames):
    res, _ = result
    scene = res.scenes[0]
    run = scene.runs["probemde"]
    assert len(run.predictions) == 4
    for p, m in zip(run.predictions, run.metrics):
        assert m == depth_metrics(p.depth, frames[scene.seed].depth)
    assert res.scenes[1].runs["probemde"].predictions == []  # arrays only for the figure scene


def test_uncertainty_section_shape(result):
    res, _ = result
    doc = json.loads(json.dumps(res.to_json(), allow_nan=False))
    uq = doc["uncertainty"]
    assert uq["nominal_levels"] == list(NOMINAL_LEVELS) and uq["u_total_units"] == "m^2"
    assert list(uq["strategies"]) == list(planner_names())          # no_sparse has no U
    for name in planner_names():
        s = uq["strategies"][name]
        assert [e["probes"] for e in s["entries"]] == [0, 4, 8, 12]
        for e in s["entries"]:
            assert set(e["mean"]) == set(UNCERTAINTY_KEYS) | {"u_total"} == set(e["ci95"])
            assert e["scenes"] == 2
            assert e["calibration"]["nominal"] == list(NOMINAL_LEVELS)
            assert len(e["calibration"]["observed_mean"]) == len(e["calibration"]["observed_ci95"]) == 11
            assert all(0.0 <= o <= 1.0 for o in e["calibration"]["observed_mean"])
            assert np.all(np.diff(e["calibration"]["observed_mean"]) >= 0)   # coverage grows with the level
        assert 0.0 <= s["u_total_fell_share"] <= 1.0 and s["u_total_ratio_mean"] > 0
        per = doc["per_scene"][name]
        assert len(per["uncertainty"]) == len(per["u_total"]) == 2 and len(per["uncertainty"][0]) == 4
        u = np.array(per["u_total"])                                # (scenes, probe counts)
        assert s["u_total_fell_share"] == pytest.approx(np.mean(u[:, -1] < u[:, 0]))
        assert s["u_total_ratio_mean"] == pytest.approx(np.mean(u[:, -1] / u[:, 0]))
        assert s["entries"][-1]["mean"]["nll_gaussian"] == pytest.approx(
            np.mean([run[-1]["nll_gaussian"] for run in per["uncertainty"]]))
        assert s["entries"][2]["calibration"]["observed_mean"][9] == pytest.approx(
            np.mean([run[2]["coverage"][9] for run in per["uncertainty"]]))
    # every strategy starts from the same 0-probe prediction
    assert len({json.dumps(uq["strategies"][n]["entries"][0]) for n in planner_names()}) == 1


def _uncertainty_by_hand(depth_m, variance_m2, gt_m):
    """The uncertainty measures written out here from their definitions (uncertainty_quality's docstring), to check
    the benchmark's against: Spearman as the Pearson correlation of ranks, Gaussian NLL with a (1 um)^2 floor,
    coverage within z_p standard deviations, z_p from the standard library's normal."""
    d, v, g = (np.asarray(a, dtype=np.float64).ravel() for a in (depth_m, variance_m2, gt_m))
    ok = np.isfinite(g) & (g > 0)
    d, v, g = d[ok], v[ok], g[ok]
    err, std = np.abs(d - g), np.sqrt(v)
    rho = float(np.corrcoef(rankdata(std), rankdata(err))[0, 1])
    vf = np.maximum(v, 1e-12)
    nll = float(np.mean(0.5 * np.log(2 * np.pi * vf) + err ** 2 / (2 * vf)))
    coverage = [float(np.mean(err <= NormalDist().inv_cdf(0.5 + p / 2) * std)) for p in NOMINAL_LEVELS]
    return {"spearman_std_abs_error": rho, "nll_gaussian": nll, "coverage": coverage,
            "coverage_68": float(np.mean(err <= std)), "coverage_95": float(np.mean(err <= 1.959963984540054 * std)),
            "pixels": int(ok.sum())}


def test_uncertainty_is_of_the_kept_predictions(result, frames):
    res, _ = result
    scene = res.scenes[0]
    gt = frames[scene.seed].depth
    doc = json.loads(json.dumps(res.to_json(), allow_nan=False))
    for name in planner_names():
        run = scene.runs[name]
        assert len(run.uncertainty) == len(run.u_total) == len(run.metrics) == len(run.predictions) == 4
        # each iteration's prediction is another one (the touches change it), so an entry of the wrong one shows
        assert all(not np.array_equal(a.variance, b.variance) for a, b in zip(run.predictions, run.predictions[1:]))
        for i, p in enumerate(run.predictions):
            want = _uncertainty_by_hand(p.depth, p.variance, gt)
            kept = doc["per_scene"][name]["uncertainty"][0][i]
            assert kept["pixels"] == want["pixels"] == int(np.isfinite(gt).sum())
            assert kept["coverage"] == pytest.approx(want["coverage"], abs=1e-12), (name, i)
            for k in ("spearman_std_abs_error", "nll_gaussian", "coverage_68", "coverage_95"):
                assert kept[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), (name, i, k)
            # U_total: the mean of U over every pixel
            assert run.u_total[i] == pytest.approx(float(np.mean(p.variance, dtype=np.float64)), rel=1e-5)
            assert doc["per_scene"][name]["u_total"][0][i] == run.u_total[i]


def test_markdown_and_figures(result, tmp_path):
    from probemde_core.evaluation.benchmark_figures import (plot_calibration, plot_metrics_vs_probes, plot_metrics_vs_seconds,
                                                 plot_planning_time, plot_scene_figure)

    res, _ = result
    doc = res.to_json()
    md = markdown_report(doc)
    assert "SqRel (mm)" in md and "RMSE (mm)" in md and "ProbeMDE (Ours) (12 probes)" in md
    rmse_mm = doc["results"]["random"][-1]["mean"]["rmse"] * 1e3
    assert f"{rmse_mm:.3f}" in md
    assert "Uncertainty quality" in md and "all strategies | 0 |" in md
    final = doc["uncertainty"]["strategies"]["probemde"]
    nll = final["entries"][-1]["mean"]["nll_gaussian"]
    assert "| ProbeMDE (Ours) | 12 | " in md and f"{nll:.2f}" in md
    assert f"| {100 * final['u_total_fell_share']:.0f} | {final['u_total_ratio_mean']:.3f}" in md
    assert "touch correction" not in md                   # the tiny ensemble has none; one that has it is named
    corrected = {**doc, "config": {**doc["config"], "touch_correction": {
        "sigma_px": 8.0, "prior_touches": 0.5, "clusters_count_once": True, "sigma_log_depth": 0.0}}}
    assert "the ensemble's touch correction σ 8 px, prior 0.5 touch, clusters counted once." in \
        markdown_report(corrected).splitlines()[0]
    # each figure by its content: about its size (figsize x 130 dpi, trimmed) and every panel drawn on; the scene
    # figure's six panels are images, filled with colour
    images = {"min_ink": 0.4, "min_colour": 0.3}
    for f, args, size_px, panels, kw in ((plot_metrics_vs_probes, (doc,), (1352, 520), (1, 2), {}),
                                         (plot_planning_time, (doc,), (845, 494), (1, 1), {}),
                                         (plot_calibration, (doc,), (1430, 572), (1, 2), {}),
                                         (plot_scene_figure, (res.scenes[0],), (1365, 858), (2, 3), images)):
        out = tmp_path / f"{f.__name__}.png"
        f(*args, out)
        assert_figure(out, size_px, panels, **kw)
    with pytest.raises(ValueError, match="no kept predictions"):
        plot_scene_figure(res.scenes[1], tmp_path / "x.png")
    with pytest.raises(ValueError, match="no simulated probing seconds"):      # ideal touches take no time
        plot_metrics_vs_seconds({"ideal": doc}, tmp_path / "s.png")


def test_fig4_names_the_split_its_scene_came_from(result):
    from probemde_core.evaluation.benchmark_figures import scene_figure_title, scene_split

    scene = result[0].scenes[0]
    assert scene_split(scene.seed) == "test" and scene_split(100001) == "val" and scene_split(150000) is None
    assert f"on test scene {scene.seed}: AbsRel" in scene_figure_title(scene, "probemde")
    assert f"on validation scene {scene.seed}:" in scene_figure_title(scene, "probemde", "val")   # as the CLI says
    title = scene_figure_title(dataclasses.replace(scene, seed=100001), "probemde")     # a val seed, no split given
    assert "on validation scene 100001" in title and "test scene" not in title


def test_touch_callable_can_fail_and_move_points(weights, frames):
    """An arm-like touch: every other probe fails, the others land one pixel right with a biased depth."""
    ens = Ensemble.load(weights)

    def flaky_touch(frame, pixels):
        out = ground_truth_touch(frame, pixels)
        out[::2, 2] = np.nan
        out[1::2, 0] = np.minimum(out[1::2, 0] + 1, RES[0] - 1)
        out[1::2, 2] *= 1.01
        return out

    res = bm.run_benchmark(ens, SEEDS[:1], iterations=2, per_iteration=4, strategies=["greedy_variance", "random"],
                           world=CachedWorld(frames, flaky_touch))
    run = res.scenes[0].runs["greedy_variance"]
    assert run.probes == [0, 4, 8]
    assert len(run.sparse_points) == 4
    assert np.all(np.isfinite(run.sparse_points))
    all_px = np.concatenate(run.pixels)
    assert len({tuple(p) for p in all_px.tolist()}) == 8  # failed pixels are not chosen again
    assert res.config["touch"] == "flaky_touch"


def test_seed_checks_and_errors(weights, frames):
    ens = Ensemble.load(weights)
    val_lo = split_seed_ranges()["val"][0]
    with pytest.raises(ProbeMDEError, match="outside the test range.*val scene"):
        bm.run_benchmark(ens, [val_lo], iterations=1, per_iteration=1, strategies=["random"])
    with pytest.raises(ProbeMDEError, match="outside the test range"):
        bm.check_seeds([5])
    bm.check_seeds([val_lo], split="val")
    with pytest.raises(ProbeMDEError, match="unknown strategy 'best'"):
        bm.run_benchmark(ens, SEEDS, strategies=["best"])
    with pytest.raises(ProbeMDEError, match="needs the RGB-only model"):
        bm.run_benchmark(ens, SEEDS, strategies=["no_sparse"])
    with pytest.raises(ProbeMDEError, match="repeat"):
        bm.run_benchmark(ens, [SEEDS[0], SEEDS[0]], strategies=["random"])
    with pytest.raises(ProbeMDEError, match="no option"):
        bm.run_benchmark(ens, SEEDS, strategies=["probemde"], planner_config={"probemde": {"stepsize": 1}})
    with pytest.warns(UserWarning, match="not checked"):
        r = bm.run_benchmark(ens, [val_lo], iterations=1, per_iteration=2, strategies=["random"], split=None,
                             world=CachedWorld({val_lo: frames[SEEDS[0]]}))
    assert r.config["split"] is None


def test_mean_ci95_and_paired_statistics():
    mean, half = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and half == pytest.approx(3.182446305 * np.std([1, 2, 3, 4], ddof=1) / 2)
    assert mean_ci95([1.0])[1] is None
    rng = np.random.default_rng(0)
    base = rng.random(30)
    ours = [dict.fromkeys(METRIC_KEYS, v - 0.1) for v in base]
    theirs = [dict.fromkeys(METRIC_KEYS, v) for v in base + rng.normal(0, 0.01, 30)]
    cmp = paired_comparison(ours, theirs)
    assert cmp["rmse"]["mean_difference"] == pytest.approx(-0.1, abs=0.01)
    assert cmp["rmse"]["p_ttest"] < 1e-6 and cmp["rmse"]["reference_better"] is True
    assert cmp["delta1"]["reference_better"] is False  # a lower delta is worse



#: The uncertainty-free designs (they look at no U) and the uncertainty-guided planners, listed by hand.
UNCERTAINTY_FREE = ("random", "spaced_random", "farthest_point")
UNCERTAINTY_GUIDED = ("greedy_variance", "stein_variance", "greedy_gradient", "probemde", "lookahead")
#: t(0.975) with one degree of freedom (two scenes): tan(0.475 pi).
T975_1DOF = 12.706204736174694


def test_guided_planners_are_paired_with_every_uncertainty_free_design(result):
    res, _ = result
    doc = json.loads(json.dumps(res.to_json(), allow_nan=False))
    versus = doc["paired_uncertainty_free"]
    pairs = sorted((g, b) for g, row in versus.items() for b in row)
    assert pairs == sorted((g, b) for g in UNCERTAINTY_GUIDED for b in UNCERTAINTY_FREE)     # 5 x 3, by hand
    for g, b in pairs:
        entry = versus[g][b]
        assert entry["probes"] == 12
        for k in METRIC_KEYS:
            # brute force: the paired difference of the two planners' final values, scene by scene
            d = np.array([s.runs[g].metrics[-1][k] - s.runs[b].metrics[-1][k] for s in res.scenes])
            got = entry["metrics"][k]
            assert got["scenes"] == 2
            assert got["mean_difference"] == pytest.approx((d[0] + d[1]) / 2, rel=1e-12, abs=1e-15), (g, b, k)
            # two scenes: the 95 % half-width is t(0.975, 1) * sd / sqrt(2) = t * |d0 - d1| / 2
            assert got["ci95"] == pytest.approx(T975_1DOF * abs(d[0] - d[1]) / 2, rel=1e-9, abs=1e-15), (g, b, k)
            if np.all(d != 0):
                # one degree of freedom: t is Cauchy, P(|T| > t) = 1 - 2 atan(t) / pi; Wilcoxon's exact p of two
                # differences is 0.5 with one sign, 1 with both
                t = abs(d.mean()) / (abs(d[0] - d[1]) / 2)
                assert got["p_ttest"] == pytest.approx(1 - 2 * math.atan(t) / math.pi, rel=1e-6), (g, b, k)
                assert got["p_wilcoxon"] == pytest.approx(0.5 if np.sign(d[0]) == np.sign(d[1]) else 1.0)
            mean = d.mean()
            better = mean > 0 if k.startswith("delta") else mean < 0                   # a higher delta is better
            assert got["reference_better"] is (bool(better) if np.any(d != 0) else None), (g, b, k)
    assert "Uncertainty-guided planners against the uncertainty-free designs" in markdown_report(doc)


def test_the_figure_check_refuses_a_blank_or_half_drawn_figure(tmp_path):
    from matplotlib.figure import Figure

    def figure(draw_right: bool, path):
        fig = Figure(figsize=(8.0, 3.0))
        left, right = fig.subplots(1, 2)
        left.plot([0, 1, 2], [1, 0, 2], color="tab:blue", lw=3)
        left.fill_between([0, 1, 2], [0, 0, 0], [1, 0.5, 1.5], color="tab:orange", alpha=0.5)
        if draw_right:
            right.imshow(np.random.default_rng(0).random((16, 16)), cmap="viridis")
        fig.savefig(path, format="png", dpi=100)
        return path

    rgb = assert_figure(figure(True, tmp_path / "both.png"), (800, 300), (1, 2))
    assert rgb.shape == (300, 800, 3)
    with pytest.raises(AssertionError, match=r"panel \(0, 1\) of \(1, 2\)"):
        assert_figure(figure(False, tmp_path / "half.png"), (800, 300), (1, 2))
    with pytest.raises(AssertionError, match="expected about 400x300"):
        assert_figure(tmp_path / "both.png", (400, 300), (1, 2))
    from PIL import Image
    Image.new("RGB", (800, 300), "white").save(tmp_path / "white.png")          # a PNG, header and all
    with pytest.raises(AssertionError, match="is blank"):
        assert_figure(tmp_path / "white.png", (800, 300))
    (tmp_path / "not.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)           # the header alone
    with pytest.raises(Exception):
        assert_figure(tmp_path / "not.png")
