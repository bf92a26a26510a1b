"""The look-ahead planner on a tiny real ensemble and a rendered test scene: the planner rules, the exclusion
radius, that its scores are the ensemble's hallucinated (relative) U, and how the benchmark and the live loop give it
its ensemble and inputs. No rclpy."""
import numpy as np
import pytest

from probemde_core.planning.lookahead import LookaheadPlanner
from probemde_core.evaluation.benchmark import run_scene
from probemde_core.camera import PinholeCamera
from probemde_core.config import split_seed_ranges
from probemde_core.wire.contract import ServerStatus
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.loop.live import LiveLoopSettings, PendingPredictions, live_loop, needs_ensemble, with_inputs
from probemde_core.planning import make_planner, needs_ensemble as planner_needs_ensemble
from probemde_core.sensing.ground_truth import GroundTruthSensor

from helpers import tiny_ensemble

SEED = split_seed_ranges()["test"][0]
RADIUS = 0.15


@pytest.fixture(scope="module")
def ens(tmp_path_factory):
    # fp32: the test recomputes scores one at a time and compares them with the batched ones
    return Ensemble.load(tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", rgb_only=False), precision="fp32")


@pytest.fixture(scope="module")
def scene():
    world = GroundTruthSensor()
    frame = world.render(SEED, 32, 32)
    return frame, np.asarray(world.allowed(frame), dtype=bool)


@pytest.fixture(scope="module")
def touched(ens, scene):
    """A prediction after three ground-truth touches, and the touched pixels."""
    frame, allowed = scene
    px = np.argwhere(allowed)[[0, len(np.argwhere(allowed)) // 2, -1]][:, ::-1]
    sparse = np.column_stack([px, frame.depth[px[:, 1], px[:, 0]]]).astype(np.float64)
    measured = np.zeros(allowed.shape, dtype=bool)
    measured[px[:, 1], px[:, 0]] = True
    return ens.predict(frame.rgb, sparse), measured


def test_prediction_carries_what_the_ensemble_was_given(ens, scene, touched):
    pred, _ = touched
    assert pred.rgb is scene[0].rgb or np.array_equal(pred.rgb, scene[0].rgb)
    assert pred.sparse_points.shape == (3, 3) and pred.members.shape == (ens.size, 32, 32)
    again = ens.predict_batch([scene[0].rgb], [pred.sparse_points])[0]
    np.testing.assert_array_equal(again.depth, pred.depth)      # the new fields change no number


@pytest.mark.parametrize("hallucination", ["members", "mean"])
def test_picks_are_free_distinct_allowed_deterministic_and_spaced(ens, scene, touched, hallucination):
    _, allowed = scene
    pred, measured = touched
    planner = make_planner("lookahead", ensemble=ens, hallucination=hallucination)
    px = planner.select(pred, measured, 5, np.random.default_rng(4), mask=allowed)
    assert px.shape == (5, 2) and px.dtype == np.int64
    assert allowed[px[:, 1], px[:, 0]].all() and not measured[px[:, 1], px[:, 0]].any()
    assert len({tuple(p) for p in px.tolist()}) == 5
    np.testing.assert_array_equal(px, planner.select(pred, measured, 5, np.random.default_rng(4), mask=allowed))
    r_px = RADIUS * 31
    touched_uv = np.argwhere(measured)[:, ::-1]
    assert np.hypot(*(px[:, None] - touched_uv[None]).transpose(2, 0, 1)).min() > r_px
    pairwise = np.hypot(*(px[:, None] - px[None]).transpose(2, 0, 1))[~np.eye(5, dtype=bool)]
    assert pairwise.min() > r_px


def test_scores_are_the_hallucinated_uncertainty_and_picks_beat_the_rejected(ens, scene, touched):
    frame, allowed = scene
    pred, measured = touched
    planner = make_planner("lookahead", ensemble=ens, candidates=8, hallucination="members", relative=False)
    px = planner.select(pred, measured, 3, np.random.default_rng(1), mask=allowed)
    pool, scores = planner.last_candidates, planner.last_scores
    assert len(pool) == 8 and np.ptp(scores) > 0
    pair = np.hypot(*(pool[:, None] - pool[None]).transpose(2, 0, 1))[~np.eye(8, dtype=bool)]
    assert pair.min() > RADIUS * 31                # no candidate is too close to another: the 3 best are picked
    picked = np.array([np.flatnonzero((pool == p).all(axis=1))[0] for p in px])
    rejected = np.setdiff1d(np.arange(8), picked)
    assert scores[picked].max() < scores[rejected].min()
    # one candidate's score recomputed directly: one touch per member at that member's own depth, averaged
    u, v = pool[rejected[0]]
    direct = np.mean([ens.predict(frame.rgb, np.vstack([pred.sparse_points, [u, v, member[v, u]]])).u_total
                      for member in pred.members])
    np.testing.assert_allclose(scores[rejected[0]], direct, rtol=1e-5)
    # one touch at the mean depth, scored by U_total (relative=False) or, the default, by the mean of
    # variance / depth^2
    after = ens.predict(frame.rgb, np.vstack([pred.sparse_points, [u, v, pred.depth[v, u]]]))
    np.testing.assert_allclose(make_planner("lookahead", ensemble=ens, relative=False).score(pred, [[u, v]]),
                               [after.u_total], rtol=1e-5)
    relative = np.mean(after.variance.astype(np.float64) / after.depth.astype(np.float64) ** 2)
    np.testing.assert_allclose(make_planner("lookahead", ensemble=ens).score(pred, [[u, v]]), [relative], rtol=1e-5)
    assert relative > 100 * after.u_total, "depths of centimetres: the relative variance is the larger number"
    # depth_power between: variance / depth (2 is the default's relative variance, 0 the paper's U)
    per_metre = np.mean(after.variance.astype(np.float64) / after.depth.astype(np.float64))
    np.testing.assert_allclose(make_planner("lookahead", ensemble=ens, depth_power=1).score(pred, [[u, v]]),
                               [per_metre], rtol=1e-5)
    np.testing.assert_allclose(make_planner("lookahead", ensemble=ens, depth_power=0).score(pred, [[u, v]]),
                               [after.u_total], rtol=1e-5)
    with pytest.raises(ProbeMDEError, match="depth_power"):
        make_planner("lookahead", depth_power=-1)


def test_members_missing_from_the_prediction_are_predicted_again(ens, scene, touched):
    """The planner node's predictions come from the server's topics, without members."""
    _, allowed = scene
    pred, measured = touched
    bare = type(pred)(depth=pred.depth, variance=pred.variance, u_total=pred.u_total, gradient=pred.gradient,
                      rgb=pred.rgb, sparse_points=pred.sparse_points)
    planner = make_planner("lookahead", ensemble=ens, hallucination="members")
    np.testing.assert_array_equal(planner.select(bare, measured, 4, np.random.default_rng(2), mask=allowed),
                                  planner.select(pred, measured, 4, np.random.default_rng(2), mask=allowed))


def test_rescoring_and_the_free_objective_keep_the_rules(ens, scene, touched):
    _, allowed = scene
    pred, measured = touched
    for kw in (dict(rescore=3), dict(objective="u_free", candidates=6), dict(objective="u_free", relative=False)):
        px = make_planner("lookahead", ensemble=ens, **kw).select(pred, measured, 4, np.random.default_rng(0),
                                                                   mask=allowed)
        assert allowed[px[:, 1], px[:, 0]].all() and not measured[px[:, 1], px[:, 0]].any()
        assert len({tuple(p) for p in px.tolist()}) == 4


def test_a_farthest_point_pool_is_the_farthest_point_design_and_picks_come_from_it(ens, scene, touched):
    _, allowed = scene
    pred, measured = touched
    planner = make_planner("lookahead", ensemble=ens, pool="farthest", candidates=8)
    px = planner.select(pred, measured, 4, np.random.default_rng(0), mask=allowed)
    design = make_planner("farthest_point").select(pred, measured, 8, np.random.default_rng(1), mask=allowed)
    np.testing.assert_array_equal(planner.last_candidates, design)          # no draw: the generator plays no part
    assert {tuple(p) for p in px.tolist()} <= {tuple(p) for p in design.tolist()}
    assert len({tuple(p) for p in px.tolist()}) == 4


def test_clear_errors_without_an_ensemble_or_the_inputs(ens, touched):
    pred, measured = touched
    with pytest.raises(ProbeMDEError, match="no ensemble.*bind"):
        make_planner("lookahead").select(pred, measured, 2, np.random.default_rng(0))
    bare = type(pred)(depth=pred.depth, variance=pred.variance, u_total=pred.u_total, gradient=pred.gradient)
    with pytest.raises(ProbeMDEError, match="Prediction.rgb"):
        make_planner("lookahead", ensemble=ens).select(bare, measured, 2, np.random.default_rng(0))
    for kw in (dict(candidates=0), dict(hallucination="median"), dict(objective="rmse"), dict(rescore=-1),
               dict(exclusion_radius=-1.0), dict(ensemble="weights/"), dict(pool="grid")):
        with pytest.raises(ProbeMDEError):
            make_planner("lookahead", **kw)
    assert planner_needs_ensemble("lookahead") and not planner_needs_ensemble("probemde")


def test_the_benchmark_binds_its_ensemble(ens):
    res = run_scene(ens, SEED, {"lookahead": make_planner("lookahead", candidates=6)}, iterations=1,
                    per_iteration=3)
    run = res.runs["lookahead"]
    assert run.probes == [0, 3] and len(run.metrics) == 2


def test_the_live_loop_binds_the_ensemble_and_fills_the_inputs(ens, scene, monkeypatch):
    frame, _ = scene
    rgb = np.repeat(np.repeat(frame.rgb, 2, axis=0), 2, axis=1)        # a 64 x 64 camera, the ensemble at 32
    settings = LiveLoopSettings(strategy="lookahead", iterations=1, per_iteration=3)
    # an arm-touch option that differs from the planner's defaults, so the test sees whether the loop applies them
    monkeypatch.setattr(LookaheadPlanner, "arm_touch_options", {"relative": True, "candidates": 5})
    assert needs_ensemble(settings) and not needs_ensemble(LiveLoopSettings(strategy="lookahead",
                                                                            exhaustive_points=30))
    pending = PendingPredictions(rgb=True)
    first = ens.predict(rgb, np.zeros((0, 3)))
    for key in ("depth", "variance", "gradient"):
        pending.add_image(5, key, getattr(first, key))
    pending.add_status(ServerStatus(image_stamp_ns=5, measurements=0, measurements_stamp_ns=0,
                                    u_total=first.u_total, predict_ms=1.0, computed=True))
    assert pending.complete(5) is None                                  # waits for the camera image
    pending.add_image(5, "rgb", rgb)
    pred, _ = pending.complete(5)
    assert pred.rgb is rgb and pred.members is None
    cam = PinholeCamera(64, 64, 40.0, 40.0, 31.5, 31.5)
    with pytest.raises(ProbeMDEError, match="ensemble"):
        live_loop(settings, pred, cam, np.random.default_rng(0))
    loop, _ = live_loop(settings, pred, cam, np.random.default_rng(0), ens)
    targets = loop.next_targets(with_inputs(pred, loop))
    assert targets.shape == (3, 2) and loop.planner.ensemble is ens
    assert loop.planner.relative and loop.planner.candidates == 5 != make_planner("lookahead").candidates, \
        "the session's touches are the arm's: the arm-touch options apply"
    loop.record(np.array([[10.0, 20.0, 0.04]]))                          # a contact on the 32 x 32 grid
    given = with_inputs(pred, loop).sparse_points                        # ... on the camera image's grid
    np.testing.assert_allclose(given, [[20.5, 40.5, 0.04]])
