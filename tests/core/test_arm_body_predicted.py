"""The tube-body limit with predicted maps (issue 36, item 2): the controller checks its nominal tubes against the
predicted surface moved safety.body_margin_std predicted standard deviations nearer, and the real tube surface
stays within safety.max_body_penetration_m on validation scenes with the shipped arm-touch ensemble's maps.

The property test draws a few attempts in the suite; the full count by an environment variable:
PROBEMDE_PREDICTED_MAP_PROBES=1000 python -m pytest tests/core/test_arm_body_predicted.py -k never_passes
"""
import os

import numpy as np
import pytest

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.body import body_penetration_m, checked_depth_m, seen_tissue, std_of_m
from probemde_core.arm.arm_config import load_arm_config, load_arm_configs
from probemde_core.arm.touch import ArmTouch
from probemde_core.sensing.arm_sensor import ArmSensor
from probemde_core.camera import PinholeCamera
from probemde_core.config import split_seed_ranges
from probemde_core.model.ensemble import Ensemble, arm_touch_weights
from probemde_core.errors import ProbeMDEError
from probemde_core.planning import with_arm_touch_options
from probemde_core.sim.airway import AirwayScene

VAL_SEEDS = split_seed_ranges()["val"]
#: attempts of the property test (each ~0.4 s of probing, plus the loop's predictions and plans)
PREDICTED_MAP_PROBES = int(os.environ.get("PROBEMDE_PREDICTED_MAP_PROBES", "8"))


def _with_k(k):
    return tuple(c.replace(**{"safety.body_margin_std": k}) for c in load_arm_configs())


def test_the_checked_surface_lies_k_standard_deviations_nearer():
    cam = PinholeCamera.from_fov(48, 48, 85.0)
    depth, std = np.full((48, 48), 0.010), np.full((48, 48), 0.001)
    on_axis = np.array([[0.0, 0.0, 0.009]])                   # 1 mm in front of the predicted wall
    exact = seen_tissue(cam, depth, _with_k(2.0), std_m=None)
    checked = seen_tissue(cam, depth, _with_k(2.0), std_m=std)
    np.testing.assert_allclose(exact.signed_distance(on_axis), [0.001], atol=2e-4)
    assert checked.signed_distance(on_axis)[0] < 0, "2 std nearer, the wall is at 8 mm: the point is inside"
    np.testing.assert_array_equal(checked.depth, depth - 2.0 * std)
    # k = 0 is the map itself, to the bit, whatever the std
    np.testing.assert_array_equal(seen_tissue(cam, depth, _with_k(0.0), std_m=std).depth, depth)
    # the arms share one map: the largest k of theirs applies
    mixed = (_with_k(1.0)[0], _with_k(3.0)[1])
    np.testing.assert_array_equal(seen_tissue(cam, depth, mixed, std_m=std).depth, depth - 3.0 * std)


def test_a_std_map_that_is_not_one_is_refused():
    depth = np.full((8, 8), 0.010)
    depth[0, 0] = np.nan
    std = np.full((8, 8), 0.001)
    std[0, 0] = np.nan                                        # no depth there: its std does not matter
    assert np.isnan(checked_depth_m(depth, std, 1.0)[0, 0])
    for bad, what in ((np.full((4, 4), 0.001), "does not match"), (-std, "not finite and non-negative"),
                      (np.where(np.eye(8, dtype=bool), np.inf, 0.001), "not finite and non-negative")):
        with pytest.raises(ProbeMDEError, match=what):
            checked_depth_m(depth, bad, 1.0)
    np.testing.assert_allclose(std_of_m(np.array([4e-6, -1e-9])), [2e-3, 0.0])


def test_body_margin_std_is_validated():
    cfg = load_arm_config()
    for bad in (-1.0, float("nan"), 11.0):
        with pytest.raises(ProbeMDEError, match="body_margin_std"):
            cfg.replace(**{"safety.body_margin_std": bad})


def test_arm_touch_sees_the_prediction_with_its_std():
    scene = AirwayScene.from_seed(VAL_SEEDS[0])
    camera = scene.camera(32, 32)
    depth, std = np.full((16, 16), 0.02), np.full((16, 16), 0.002)
    touch = ArmTouch(scene, camera, _with_k(1.5), np.random.default_rng(0))
    touch.see(depth, std)                                     # a map of half the camera's resolution
    np.testing.assert_array_equal(touch.tissue.depth, depth - 1.5 * std)
    assert touch.tissue.camera.width == 16
    touch.see(depth, None)                                    # an exact map: as it is
    np.testing.assert_array_equal(touch.tissue.depth, depth)


class RecordingArmWorld(ArmSensor):
    """The benchmark's arm world, keeping each strategy's sensor to read its probes afterwards."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.touchers = []

    def toucher(self, frame, strategy):
        touch = super().toucher(frame, strategy)
        self.touchers.append(touch)
        return touch


@pytest.fixture(scope="module")
def arm_touch_ensemble():
    return Ensemble.load(arm_touch_weights(), precision="fp32")


def test_the_real_tube_surface_never_passes_its_limit_with_predicted_maps(arm_touch_ensemble):
    """The live loop's maps: the shipped arm-touch ensemble's prediction of each iteration (with its std), the
    session's planner, both arms, re-plans; every attempt's real tube surface, measured on every control sample of
    the recorded path and over the whole attempt (a re-started approach included), stays within the limit."""
    cfgs = load_arm_configs()
    limit = min(c.safety.max_body_penetration_m for c in cfgs)
    strategy = "probemde"
    attempts, deepest = 0, 0.0
    for seed in range(VAL_SEEDS[0], VAL_SEEDS[1]):
        world = RecordingArmWorld(cfgs, seed=0)
        result = bm.run_benchmark(arm_touch_ensemble, [seed], iterations=5 if PREDICTED_MAP_PROBES > 25 else 1,
                                  per_iteration=min(5, PREDICTED_MAP_PROBES), strategies=[strategy], split="val",
                                  planner_config=with_arm_touch_options({}, [strategy]), world=world, retries=2)
        run = result.scenes[0].runs[strategy]
        (touch,) = world.touchers
        assert len(touch.results) == run.probes[-1] == len(run.body_press_m), "every attempt is measured"
        doc = result.to_json()                                # and reported: per attempt, and the deepest
        assert doc["per_scene"][strategy]["body_press_m"] == [run.body_press_m]
        assert doc["body_press"][strategy]["attempts"] == len(run.body_press_m)
        assert doc["body_press"][strategy]["max_m"] == max(run.body_press_m)
        for r, press in zip(touch.results, run.body_press_m):
            arm = next(a for a in touch.arms if a.cfg.name == r.arm)
            if len(r.actuators):
                every = float(body_penetration_m(*arm.true_body(r.actuators), touch.scene).max())
                deepest = max(deepest, every)
                assert every <= limit, f"scene {seed}, {r.arm} arm at {r.pixel}: the tubes pressed {every * 1e3:.3f} mm"
            assert press == r.max_body_penetration_m <= limit, f"scene {seed}, {r.arm} arm at {r.pixel}"
            deepest = max(deepest, press)
        attempts += len(touch.results)
        if attempts >= PREDICTED_MAP_PROBES:
            break
    assert attempts >= PREDICTED_MAP_PROBES
    assert deepest > 0.0, "the tubes touched tissue: the limit was tested, not idle"
