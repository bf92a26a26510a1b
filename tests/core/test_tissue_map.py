"""A tissue map is valid or it is not used (arm/tissue_map.py), the body check has no silent skip (a tissue is
required; NO_BODY_CHECK is the named way out), and a batch stepped one probe at a time (arm/batch.py) can stop
between probes."""
import inspect

import numpy as np
import pytest

from probemde_core.arm import probe as probe_module
from probemde_core.arm import touch as touch_module
from probemde_core.arm import workspace
from probemde_core.arm.batch import SteppedBatch
from probemde_core.arm.body import NO_BODY_CHECK, seen_tissue
from probemde_core.arm.arm_config import load_arm_config, load_arm_configs
from probemde_core.arm.probe import SimulatedArm, probe, probe_target, standoff_range_m
from probemde_core.arm.tissue_map import TissueMapLimits, TissueMaps, map_camera, tissue_map_problem
from probemde_core.arm.touch import ArmTouch, iter_probe_batch, probe_batch, visiting_order
from probemde_core.arm.workspace import assign_arms, reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.errors import ProbeMDEError
from probemde_core.model.map_sanity import MapSanity
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

RES = 32
SEED = split_seed_ranges()["test"][0]
S = 1_000_000_000                          # one second in ns
LIMITS = TissueMapLimits()


@pytest.fixture(scope="module")
def world():
    scene = AirwayScene.from_seed(SEED)
    return scene, render_frame(scene, RES, RES)


def problem(frame, depth=None, variance=None, stamp=10 * S, reference=11 * S, **kw):
    depth = np.asarray(frame.depth, dtype=np.float64) if depth is None else depth
    variance = np.full(depth.shape, 1e-6) if variance is None else variance
    return tissue_map_problem(depth, variance, frame.camera, stamp, reference, LIMITS, **kw)


def test_a_good_prediction_is_a_valid_map_at_its_own_or_a_scaled_size(world):
    scene, frame = world
    assert problem(frame) is None
    half = render_frame(scene, RES // 2, RES // 2)          # the ensemble's grid: the camera scaled
    assert tissue_map_problem(half.depth, np.zeros_like(half.depth), frame.camera, 0, 0, LIMITS) is None
    assert tissue_map_problem(half.depth, np.zeros_like(half.depth), frame.camera, 0, 0, LIMITS,
                              own_camera=half.camera) is None
    assert map_camera(frame.camera, half.depth.shape) == frame.camera.scaled(RES // 2, RES // 2)
    holes = np.asarray(frame.depth, dtype=np.float64).copy()
    holes.ravel()[:int(0.05 * holes.size)] = np.nan          # a few holes: still a map
    assert problem(frame, holes) is None


@pytest.mark.parametrize("case, expected", [
    ("nan", "hold a depth"), ("zero", "hold a depth"), ("negative", "outside"), ("far", "outside"),
    ("near", "outside"), ("holes", "hold a depth"), ("wrong_size", "does not fit the camera"),
    ("not_2d", "not a 2-D image")])
def test_an_invalid_depth_is_refused_with_its_reason(world, case, expected):
    scene, frame = world
    d = np.asarray(frame.depth, dtype=np.float64)
    depth = {"nan": np.full_like(d, np.nan), "zero": np.zeros_like(d), "negative": -d, "far": d * 100.0,
             "near": np.where(np.arange(d.size).reshape(d.shape) == 7, 1e-4, d),
             "holes": np.where(np.arange(d.size).reshape(d.shape) % 2 == 0, np.nan, d),
             "wrong_size": d[:, : RES // 2], "not_2d": d.ravel()}[case]
    reason = problem(frame, depth, np.zeros(depth.shape))
    assert reason is not None and expected in reason, reason


def test_the_variance_the_camera_info_the_stamp_and_the_planned_prediction_are_checked(world):
    scene, frame = world
    d = np.asarray(frame.depth, dtype=np.float64)
    assert "variance is not finite" in problem(frame, variance=np.full_like(d, np.nan))
    assert "variance is not finite" in problem(frame, variance=np.full_like(d, -1e-6))
    assert "does not match the map" in problem(frame, variance=np.zeros((RES, RES // 2)))
    other = frame.camera.scaled(RES, RES)
    wrong_optics = type(other)(RES, RES, other.fx * 1.5, other.fy * 1.5, other.cx, other.cy)
    assert "camera info" in problem(frame, own_camera=wrong_optics)
    assert "does not match its camera info" in problem(frame, own_camera=frame.camera.scaled(RES // 2, RES // 2))
    assert "stale" in problem(frame, stamp=0, reference=60 * S)
    assert problem(frame, stamp=0, reference=int(LIMITS.max_age_s * S)) is None      # at the limit: still valid
    assert "after the targets" in problem(frame, stamp=100 * S, reference=0)
    assert "planned from" in problem(frame, planned_stamp_ns=9 * S)
    assert problem(frame, planned_stamp_ns=10 * S) is None


def test_limits_must_be_sensible():
    for bad in ({"min_valid_share": 0.0}, {"min_depth_m": 0.0}, {"min_depth_m": 1.0, "max_depth_m": 0.5},
                {"max_age_s": float("inf")}):
        with pytest.raises(ProbeMDEError, match="tissue map"):
            TissueMapLimits(**bad)
    with pytest.raises(ProbeMDEError, match="max_u_ratio must be positive"):
        TissueMapLimits(max_u_ratio=-1.0)


def test_a_map_whose_server_sanity_figure_fails_a_limit_is_refused(world):
    """The MDE server's figure for the map's stamp, where it came: a map within the limits passes, one beyond
    either is refused naming the figure and the limit; a map without a figure is judged on the rest."""
    scene, frame = world
    assert problem(frame, sanity=MapSanity(0.05, 0.6, 0.3)) is None
    assert problem(frame, sanity=None) is None
    reason = problem(frame, sanity=MapSanity(0.4, 0.6, 0.3))
    assert "sanity figure fails" in reason and "touch residual 0.4" in reason and "max_touch_residual 0.25" in reason
    assert "max_u_ratio 1.5" in problem(frame, sanity=MapSanity(0.05, 0.1, 2.0))
    tight = TissueMapLimits(max_touch_residual=0.01)
    assert "max_touch_residual 0.01" in tissue_map_problem(frame.depth, np.zeros_like(frame.depth), frame.camera,
                                                           0, 0, tight, sanity=MapSanity(0.05, 0.1, 0.3))
    maps = TissueMaps()
    maps.add(5 * S, depth_m=np.ones((2, 2)), variance_m2=np.zeros((2, 2)))
    assert not maps.sanity_may_come(maps.maps[5 * S])               # no server has published a figure
    maps.add(6 * S, sanity=MapSanity(0.05, 0.1, 2.0))               # the server's status comes first
    assert maps.sanity_may_come(maps.maps[5 * S])                   # now a map's figure may be on its way
    assert maps.select(7 * S)[0].stamp_ns == 5 * S                  # a figure alone is no map
    maps.add(6 * S, depth_m=np.asarray(frame.depth, np.float64), variance_m2=np.zeros((RES, RES)))
    m, _ = maps.select(7 * S)
    assert m.stamp_ns == 6 * S and not maps.sanity_may_come(m)
    assert "max_u_ratio" in m.problem(frame.camera, 7 * S, LIMITS)


def test_maps_pair_depth_and_variance_by_stamp_and_follow_the_planners_prediction():
    maps = TissueMaps(keep=3, plans=3)
    assert maps.select(5 * S) == (None, None)                       # nothing yet: wait
    maps.add(1 * S, depth_m=np.ones((2, 2)))
    assert maps.select(5 * S) == (None, None)                       # a depth without its variance: wait
    maps.add(1 * S, variance_m2=np.zeros((2, 2)))
    m, plan = maps.select(5 * S)
    assert m.stamp_ns == 1 * S and plan is None                     # no planner: the latest complete map
    maps.add(2 * S, depth_m=np.ones((2, 2)), variance_m2=np.zeros((2, 2)))
    assert maps.select(5 * S)[0].stamp_ns == 2 * S
    assert not maps.plan_may_come(0)                                # no planner has spoken: none to wait for
    maps.planned(4 * S, 1 * S)                                      # the planner planned from stamp 1
    assert maps.plan_may_come(4 * S) and not maps.plan_may_come(3 * S)   # none since targets stamped 4 s
    assert maps.select(5 * S)[0].stamp_ns == 1 * S
    assert maps.select(3 * S)[0].stamp_ns == 2 * S                  # targets sent before that status: latest
    maps.planned(6 * S, 3 * S)                                      # planned from a prediction not here yet
    assert maps.select(7 * S) == (None, 3 * S)
    maps.add(3 * S, error="its depth is unreadable: bad encoding")
    m, plan = maps.select(7 * S)
    assert plan == 3 * S and m.problem(None, 7 * S, LIMITS) == "its depth is unreadable: bad encoding"
    for t in (4, 5, 6):                                             # keep=3: stamp 1 is dropped
        maps.add(t * S, depth_m=np.ones((2, 2)), variance_m2=np.zeros((2, 2)))
    assert sorted(maps.maps) == [4 * S, 5 * S, 6 * S]
    assert maps.maps[4 * S].depth_m is maps.maps[6 * S].depth_m          # the same image again: kept once
    maps.planned(8 * S, 1 * S)
    m, plan = maps.select(9 * S)
    assert plan == 1 * S and "was not received or is no longer held" in m.error


def test_every_body_check_function_needs_a_tissue_and_none_is_no_silent_skip(world):
    """No default: a call without a tissue fails (TypeError), None fails with a clear error; NO_BODY_CHECK is the one
    way to skip the check."""
    scene, frame = world
    cfg = load_arm_config()
    for fn in (probe, probe_target, standoff_range_m, touch_module.batch_order, visiting_order, probe_batch,
               iter_probe_batch, assign_arms):
        p = inspect.signature(fn).parameters["tissue"]
        assert p.default is inspect.Parameter.empty, fn.__name__
    for cls in (probe_module._ProbeRun, probe_module._Trace):
        assert inspect.signature(cls).parameters["tissue"].default is inspect.Parameter.empty
    arm = SimulatedArm(cfg, np.random.default_rng(0))
    px = np.argwhere(reachability_mask(frame.camera, frame.depth, cfg))[:1, ::-1].astype(np.float64)
    with pytest.raises(TypeError, match="tissue"):
        probe(scene, frame.camera, px[0], arm=arm)
    with pytest.raises(ProbeMDEError, match="no tissue to check the tube bodies against"):
        probe(scene, frame.camera, px[0], arm=arm, tissue=None, transit="channel")
    with pytest.raises(ProbeMDEError, match="no tissue to check"):
        probe_batch([arm], scene, frame.camera, px, np.random.default_rng(0), None)
    with pytest.raises(ProbeMDEError, match="no tissue to check"):
        workspace.assign_arms(frame.camera, px, load_arm_configs(), tissue=None)
    with pytest.raises(ProbeMDEError, match="no tissue to check"):
        standoff_range_m(frame.camera, px[0], None, cfg)
    touch = ArmTouch(scene, frame.camera, cfg, np.random.default_rng(0))
    with pytest.raises(ProbeMDEError, match=r"see\(depth_m, std_m\) first"):
        touch(px)
    assert probe(scene, frame.camera, px[0], arm=arm, tissue=NO_BODY_CHECK, transit="channel").status in probe_module.STATUSES
    assert repr(NO_BODY_CHECK) == "NO_BODY_CHECK"


def test_a_stepped_batch_stops_between_probes_and_keeps_what_it_probed(world):
    """The first probes of a batch stopped early are those of the whole batch (same order, same draws)."""
    scene, frame = world
    cfgs = load_arm_configs()
    d = np.asarray(frame.depth, dtype=np.float64)
    v, u = np.nonzero(reachability_mask(frame.camera, d, cfgs))
    px = np.stack([u, v], 1)[np.random.default_rng(2).choice(len(u), 3, replace=False)].astype(np.float64)

    def run(stop_after):
        rng = np.random.default_rng(7)
        arms = [SimulatedArm(c, rng) for c in cfgs]
        tissue = seen_tissue(frame.camera, d, cfgs, std_m=None)
        batch = SteppedBatch(iter_probe_batch(arms, scene, frame.camera, px, rng, tissue), len(px))
        order = []
        while len(order) < stop_after and (out := batch.step()) is not None:
            order.append(out[0])
        return batch, order

    full, order = run(10)
    assert full.step() is None and full.done and full.unprobed == 0 and sorted(order) == [0, 1, 2]
    part, first = run(2)
    assert first == order[:2] and part.unprobed == 1 and part.results[order[2]] is None
    for i in first:
        np.testing.assert_array_equal(part.results[i].tip_path_m, full.results[i].tip_path_m)
    kept = [i for i in range(3) if part.results[i] is not None and part.results[i].status == "contact"]
    np.testing.assert_array_equal(part.contacts()[:, :3], [full.results[i].sensed_point_m for i in kept])
    assert part.contacts().shape == (len(kept), 5)
