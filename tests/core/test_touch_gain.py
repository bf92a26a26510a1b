"""planning.touch_gain, look-ahead's learned surrogate: its features, its fit, its file, and look-ahead picking
by it (scorer='surrogate'); bench/lookahead_gain.py, which fits it, in tests/bench/test_bench_cli.py."""
import json

import numpy as np
import pytest
from scipy.stats import spearmanr

from bench.lookahead_gain import CANDIDATES, relative_gains, stack_states, state_gains
from probemde_core.config import split_seed_ranges
from probemde_core.errors import ProbeMDEError
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning import make_planner
from probemde_core.planning.touch_gain import (FEATURES, GAIN_FILE, TouchGainModel, gain_features,
                                               relative_variance)
from probemde_core.sensing.ground_truth import GroundTruthSensor
from helpers import tiny_ensemble

TRAIN = split_seed_ranges()["train"][0] + 50000


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A tiny ensemble with a surrogate fitted to its own gains on 10 training-split states, and those states."""
    directory = tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", rgb_only=False)
    ens = Ensemble.load(directory, precision="fp32")
    world = GroundTruthSensor()
    states = stack_states([state_gains(seed, ens, world) for seed in range(TRAIN, TRAIN + 10)])
    features, gains = states["features"], relative_gains(states)
    TouchGainModel.fit(features, gains).save(directory / GAIN_FILE)
    return ens, directory, features, gains


def test_features_follow_the_maps_they_come_from():
    vrel = np.full((32, 32), 1e-3, np.float32)
    depth = np.full((32, 32), 0.04, np.float32)
    measured = np.zeros((32, 32), bool)
    measured[5, 7] = True
    f = gain_features(vrel, depth, measured)
    assert f.shape == (len(FEATURES), 32, 32) and f.dtype == np.float32
    log_vrel, distance = f[FEATURES.index("log_vrel")], f[FEATURES.index("log1p_touch_distance")]
    np.testing.assert_allclose(log_vrel, np.log(1e-3), rtol=1e-6)
    np.testing.assert_allclose(f[FEATURES.index("log_depth")], np.log(0.04), rtol=1e-6)
    assert distance[5, 7] == 0 and distance[5, 8] == pytest.approx(np.log1p(4.0))   # in pixels of a 128 grid
    assert f[FEATURES.index("radius")][16, 16] < f[FEATURES.index("radius")][0, 0]
    np.testing.assert_allclose(relative_variance(np.array([4e-6]), np.array([0.02])), [1e-2], rtol=1e-6)


def test_the_fit_recovers_a_quadratic_ranking_and_the_file_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 48, len(FEATURES))) * rng.uniform(0.5, 3, len(FEATURES)) + rng.normal(size=len(FEATURES))
    z = (x - x.reshape(-1, x.shape[-1]).mean(0)) / x.reshape(-1, x.shape[-1]).std(0)
    y = 2 * z[..., 0] - z[..., 3] + 0.5 * z[..., 1] * z[..., 6]         # a gain of two features and a product
    model = TouchGainModel.fit(x, y, ridge=1e-6)
    ranks = [spearmanr(p, g)[0] for p, g in zip(model.predict(x), y)]      # the fit ranks within an image
    assert min(ranks) > 0.98, ranks
    model.save(tmp_path / GAIN_FILE)
    again = TouchGainModel.load(tmp_path / GAIN_FILE)
    np.testing.assert_array_equal(again.predict(x), model.predict(x))
    doc = json.loads((tmp_path / GAIN_FILE).read_text())
    doc["features"] = doc["features"][:-1]
    (tmp_path / "old.json").write_text(json.dumps(doc))
    with pytest.raises(ProbeMDEError, match="fitted on other features"):
        TouchGainModel.load(tmp_path / "old.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ProbeMDEError, match="is not a probemde-touch-gain file"):
        TouchGainModel.load(tmp_path / "other.json")


def test_the_surrogate_fits_the_ensembles_own_gains(fitted):
    """The exact gains are the look-ahead planner's scores; the fit explains most of their ranking in-sample."""
    ens, directory, features, gains = fitted
    assert features.shape == (10, CANDIDATES, len(FEATURES)) and np.isfinite(gains).all()
    predicted = TouchGainModel.load(directory / GAIN_FILE).predict(features)
    r = np.mean([np.corrcoef(p, g)[0, 1] for p, g in zip(predicted, gains)])
    assert r > 0.7, r


def test_lookahead_with_the_surrogate_picks_the_pool_by_its_gain(fitted):
    ens, directory, _, _ = fitted
    world = GroundTruthSensor()
    frame = world.render(split_seed_ranges()["test"][0], 32, 32)
    allowed = np.asarray(world.allowed(frame), bool)
    px = np.argwhere(allowed)[[0, -1]][:, ::-1]
    measured = np.zeros(allowed.shape, bool)
    measured[px[:, 1], px[:, 0]] = True
    pred = ens.predict(frame.rgb, np.column_stack([px, frame.depth[px[:, 1], px[:, 0]]]))
    planner = make_planner("lookahead", ensemble=ens, scorer="surrogate", candidates=64)
    picks = planner.select(pred, measured, 5, np.random.default_rng(3), mask=allowed)
    pool, scores = planner.last_candidates, planner.last_scores
    assert len(pool) == 64 and allowed[picks[:, 1], picks[:, 0]].all() and not measured[picks[:, 1], picks[:, 0]].any()
    assert len({tuple(p) for p in picks.tolist()}) == 5 and {tuple(p) for p in picks.tolist()} <= {tuple(p) for p in pool.tolist()}
    model = TouchGainModel.load(directory / GAIN_FILE)
    features = gain_features(relative_variance(pred.variance, pred.depth), pred.depth, measured)
    np.testing.assert_allclose(scores, -model.predict(np.moveaxis(features, 0, -1))[pool[:, 1], pool[:, 0]])
    np.testing.assert_array_equal(picks[0], pool[np.argmin(scores)])       # the best first
    auto = make_planner("lookahead", ensemble=ens, candidates=64)              # the default scorer: auto
    assert auto.scores_with == "surrogate"
    np.testing.assert_array_equal(picks, auto.select(pred, measured, 5, np.random.default_rng(3), mask=allowed))
    # options the surrogate was not fitted to, or an ensemble without one: the ensemble scores
    assert make_planner("lookahead", ensemble=ens, depth_power=1).scores_with == "ensemble"
    assert make_planner("lookahead", ensemble=ens, rescore=2).scores_with == "ensemble"
    assert make_planner("lookahead", ensemble=ens, scorer="ensemble").scores_with == "ensemble"


def test_a_surrogate_that_is_missing_or_cannot_be_used_is_refused_by_name(tmp_path):
    bare = Ensemble.load(tiny_ensemble(tmp_path / "bare", rgb_only=False), precision="fp32")
    with pytest.raises(ProbeMDEError, match=f"has no look-ahead surrogate \\({GAIN_FILE}\\)"):
        make_planner("lookahead", ensemble=bare, scorer="surrogate")
    assert make_planner("lookahead", ensemble=bare).scores_with == "ensemble"
    with pytest.raises(ProbeMDEError, match="rescore asks the ensemble again"):
        make_planner("lookahead", scorer="surrogate", rescore=2)
    with pytest.raises(ProbeMDEError, match="scorer must be one of auto, ensemble, surrogate"):
        make_planner("lookahead", scorer="oracle")
