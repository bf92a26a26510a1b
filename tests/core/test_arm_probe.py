"""Probing simulated airways with the simulated arms: contact accuracy, safety (both arms), statuses, the
union of the arms' reach, which arm a target goes to, touch callable.

`probemde probe` (the CLI) is tested in tests/cli/test_cli_probe.py."""
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from probemde_core.arm.body import NO_BODY_CHECK, DepthMapTissue, body_penetration_m
from probemde_core.arm.arm_config import DEFAULT_ARMS, load_arm_config, load_arm_configs
from probemde_core.arm.contact import contact_signal_pf, detect_contact
from probemde_core.arm.policy import ProbePolicy
from probemde_core.arm.probe import STATUSES, SimulatedArm, probe
from probemde_core.arm.touch import ArmTouch, probe_batch
from probemde_core.arm.safety import path_length_from
from probemde_core.arm.workspace import arm_workspace, assign_arms, predicted_reachability_mask, reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.mesh_scene import MeshScene

RES = 40
TEST_SEEDS = split_seed_ranges()["test"]


@pytest.fixture(scope="module")
def cfg():
    return load_arm_config()


@pytest.fixture(scope="module")
def world():
    scene = AirwayScene.from_seed(TEST_SEEDS[0])
    frame = render_frame(scene, RES, RES)
    return scene, frame


@pytest.fixture(scope="module")
def mask(world, cfg):
    scene, frame = world
    return reachability_mask(frame.camera, frame.depth, cfg)


def pick(mask_2d, n, seed=0):
    v, u = np.nonzero(mask_2d)
    idx = np.random.default_rng(seed).choice(len(u), size=n, replace=False)
    return [(int(u[i]), int(v[i])) for i in idx]


def test_reachability_mask_shape_and_edge_cases(world, mask, cfg):
    scene, frame = world
    assert mask.shape == (RES, RES) and mask.dtype == bool
    assert 0.05 < mask.mean() < 0.95
    depth = frame.depth.copy()
    depth[:] = np.nan
    assert not reachability_mask(frame.camera, depth, cfg).any()
    depth[:] = cfg.probing.max_range_m * 2            # beyond the probing range
    assert not reachability_mask(frame.camera, depth, cfg).any()
    with pytest.raises(ValueError):
        reachability_mask(frame.camera, frame.depth[:-1], cfg)


def test_a_reach_margin_keeps_the_pixels_reached_in_the_mean_and_in_a_shallower_wall(world):
    scene, frame = world
    cfgs = load_arm_configs()
    depth = np.asarray(frame.depth, dtype=np.float64)
    std = np.full_like(depth, 0.5e-3)                                  # 0.5 mm everywhere
    mean_only = reachability_mask(frame.camera, depth, cfgs)
    np.testing.assert_array_equal(predicted_reachability_mask(frame.camera, depth, std ** 2, cfgs), mean_only)
    margin = predicted_reachability_mask(frame.camera, depth, std ** 2, cfgs, margin_std=2.0)
    np.testing.assert_array_equal(margin, mean_only & reachability_mask(frame.camera, depth - 1e-3, cfgs))
    assert margin.sum() < mean_only.sum() and margin.any()             # stricter, not empty
    np.testing.assert_array_equal(predicted_reachability_mask(frame.camera, depth, 0 * std, cfgs, 2.0), mean_only)
    with pytest.raises(ProbeMDEError, match="needs the predicted variance"):
        predicted_reachability_mask(frame.camera, depth, None, cfgs, margin_std=1.0)


def test_probing_reachable_pixels_gives_contact_with_small_error(world, mask, cfg):
    scene, frame = world
    arm = SimulatedArm(cfg, np.random.default_rng(1))
    for u, v in pick(mask, 4):
        r = probe(scene, frame.camera, (u, v), arm=arm, tissue=NO_BODY_CHECK, transit="channel")      # the tip's accuracy alone
        assert r.status == "contact", r.reason
        assert abs(r.error_m) < 0.0025                    # model error + indentation: ~1 mm
        assert np.hypot(r.measured_uv[0] - u, r.measured_uv[1] - v) < 1.5
        assert abs(r.depth_m - frame.depth[v, u]) < 0.004   # and near the pixel's rendered depth
        assert 0 < r.max_penetration_m <= cfg.safety.max_penetration_m
        assert r.duration_s > 0 and len(r.signal_pf) == len(r.tip_path_m) == len(r.time_s)
        assert r.compute_s < 5.0


def test_perfect_arm_measures_the_indented_surface(world, mask):
    """Without model or encoder errors the only error left is the tissue indentation before detection; the
    reported depth is the tip's less the sensor's calibrated offset, on the tip's own pixel."""
    scene, frame = world
    cfg = load_arm_config().replace(**{"model_error.curvature_rel_std": 0.0, "model_error.base_offset_std_m": 0.0,
                                       "model_error.base_rotation_std_deg": 0.0, "encoder.rotation_std_rad": 0.0,
                                       "encoder.translation_std_m": 0.0})
    arm = SimulatedArm(cfg, np.random.default_rng(2))
    raw, reported = [], []
    for px in pick(mask, 3, seed=5):
        r = probe(scene, frame.camera, px, arm=arm, tissue=NO_BODY_CHECK, transit="channel")     # the tip's measurement alone
        assert r.status == "contact"
        raw.append(r.error_m + cfg.sensor.depth_offset_m)
        reported.append(r.error_m)
        assert np.allclose(r.sensed_tip_m, r.true_contact_m, atol=1e-6)    # samples interpolate FK nodes
        sd = scene.signed_distance(r.true_contact_m[None])[0]
        lo, hi = cfg.sensor.indentation_m - 1e-4, cfg.sensor.indentation_m + 1e-4
        assert lo < -sd < hi
        assert 0 <= r.error_m + cfg.sensor.depth_offset_m < 0.002   # the raw tip reads deep, never shallow
        assert r.depth_m == pytest.approx(r.sensed_tip_m[2] - cfg.sensor.depth_offset_m, abs=1e-12)
        tip_uv, _ = frame.camera.project(r.sensed_tip_m[None])
        assert np.allclose(tip_uv[0], r.measured_uv, atol=1e-9)
    assert np.mean(np.abs(reported)) < np.mean(raw)      # the offset brings the touches nearer the surface


#: probes per arm the safety property tests draw: 10 in `make test`; the slow sweep sets 500 (1,000 probes in all, and
#: as many on the branching mesh):
#: PROBEMDE_PROPERTY_PROBES=500 python -m pytest tests/core/test_arm_probe.py -k never_breaks
PROPERTY_PROBES = int(os.environ.get("PROBEMDE_PROPERTY_PROBES", "10"))


def _perfect(cfg):
    """``cfg`` with a perfect model: the real arm is the nominal one the controller checks."""
    return cfg.replace(**{"model_error.curvature_rel_std": 0.0, "model_error.base_offset_std_m": 0.0,
                          "model_error.base_rotation_std_deg": 0.0})


@pytest.mark.parametrize("arm_file", DEFAULT_ARMS)
@settings(max_examples=PROPERTY_PROBES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(TEST_SEEDS[0], TEST_SEEDS[0] + 50), u=st.floats(0, 23), v=st.floats(0, 23),
       arm_seed=st.integers(0, 10_000))
def test_probe_never_breaks_the_penetration_or_joint_limits(arm_file, seed, u, v, arm_seed):
    """Tip and joint limits always; the tube bodies' limit whenever the controller knows the tissue and its model
    is the arm (the body check's guarantee; with model errors and a predicted map it is measured in BENCHMARKS)."""
    cfg = _perfect(load_arm_config(arm_file))
    scene = AirwayScene.from_seed(seed)
    camera = scene.camera(24, 24)
    arm = SimulatedArm(cfg, np.random.default_rng(arm_seed))
    _assert_within_limits(probe(scene, camera, (u, v), arm=arm, tissue=scene, transit="channel"), arm, scene)


@pytest.mark.parametrize("arm_file", DEFAULT_ARMS)
@settings(max_examples=max(PROPERTY_PROBES // 3, 2), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(TEST_SEEDS[0], TEST_SEEDS[0] + 50),
       pixels=st.lists(st.tuples(st.floats(0, 23), st.floats(0, 23)), min_size=3, max_size=3),
       arm_seed=st.integers(0, 10_000))
def test_direct_transits_between_probes_never_break_the_limits(arm_file, seed, pixels, arm_seed):
    """The same guarantee over a sequence of probes with transit 'direct': each starts where the last one parked
    the arm, and its recorded path includes the move from there (the back-off retraces a recorded path)."""
    cfg = _perfect(load_arm_config(arm_file))
    scene = AirwayScene.from_seed(seed)
    camera = scene.camera(24, 24)
    arm = SimulatedArm(cfg, np.random.default_rng(arm_seed))
    for uv in pixels:
        start = arm.pose()
        r = probe(scene, camera, uv, arm=arm, tissue=scene, transit="direct")
        _assert_within_limits(r, arm, scene)
        if len(r.actuators):                    # parked where the sensor reads free space (no tare in contact)
            assert arm.parked is not None
            rest_sd = scene.signed_distance(arm.true_tip(arm.parked))
            assert contact_signal_pf(rest_sd, cfg.sensor)[0] < 0.5 * cfg.sensor.threshold_pf
        else:
            np.testing.assert_array_equal(arm.pose(), start)                    # nothing moved: still there


@pytest.mark.parametrize("arm_file", DEFAULT_ARMS)
@settings(max_examples=PROPERTY_PROBES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(TEST_SEEDS[0], TEST_SEEDS[0] + 50), view=st.integers(0, 7), u=st.floats(0, 23),
       v=st.floats(0, 23), arm_seed=st.integers(0, 10_000))
def test_probe_on_a_branching_mesh_never_breaks_the_limits(arm_file, seed, view, u, v, arm_seed):
    """The same guarantee inside the shipped branching airway mesh (views along its lumen, bronchi included): the
    contact model and the body check read the mesh's signed distance."""
    cfg = _perfect(load_arm_config(arm_file))
    scene = MeshScene.from_seed(seed, view)
    arm = SimulatedArm(cfg, np.random.default_rng(arm_seed))
    _assert_within_limits(probe(scene, scene.camera(24, 24), (u, v), arm=arm, tissue=scene, transit="channel"),
                          arm, scene)


def test_a_perfect_arm_touches_a_mesh_at_its_surface():
    """On a mesh as on the procedural airway, a contact is felt at the sensor's indentation into the exact surface
    (within 0.05 mm), and the reported depth is the rendered depth of the ray within the sensor's error."""
    cfg = load_arm_config().replace(**{"model_error.curvature_rel_std": 0.0, "model_error.base_offset_std_m": 0.0,
                                       "model_error.base_rotation_std_deg": 0.0, "encoder.rotation_std_rad": 0.0,
                                       "encoder.translation_std_m": 0.0})
    contacts = 0
    for view in range(4):
        scene = MeshScene.from_seed(TEST_SEEDS[0], view)
        frame = render_frame(scene, 32, 32)
        mask = reachability_mask(frame.camera, frame.depth, (cfg,))
        for px in pick(mask, 2, seed=view) if mask.sum() >= 2 else []:
            r = probe(scene, frame.camera, px, arm=SimulatedArm(cfg, np.random.default_rng(view)),
                      tissue=NO_BODY_CHECK, transit="channel")
            if r.status != "contact":
                continue
            contacts += 1
            sd = float(scene.signed_distance(r.true_contact_m[None])[0])
            assert abs(-sd - cfg.sensor.indentation_m) < 5e-5
            assert abs(r.error_m) < 2e-3
    assert contacts >= 3


def _assert_within_limits(r, arm, scene):
    cfg = arm.cfg
    assert r.status in STATUSES and r.arm == cfg.name
    assert r.max_penetration_m <= cfg.safety.max_penetration_m
    assert r.max_body_penetration_m <= cfg.safety.max_body_penetration_m
    if len(r.tip_path_m):
        assert (-scene.signed_distance(r.tip_path_m)).max() <= cfg.safety.max_penetration_m
        assert ((r.actuators >= arm.lower) & (r.actuators <= arm.upper)).all()
        body = body_penetration_m(*arm.true_body(r.actuators), scene)           # every sample, not the stride
        assert body.max() <= cfg.safety.max_body_penetration_m
    if r.status == "contact":
        assert np.isfinite(r.depth_m) and np.isfinite(r.error_m)
    else:
        assert np.isnan(r.depth_m) and r.measured_uv is None and r.reason


def test_pixel_with_tissue_nearer_than_the_arm_can_reach_is_unreachable(world, mask, cfg):
    """Peripheral wall close to the lens: the arm cannot bend onto the ray before the tissue, so the tip
    meets tissue on its approach; that touch is not of the requested ray and must not be reported as one."""
    scene, frame = world
    near = ~mask & np.isfinite(frame.depth) & (frame.depth < 0.006)
    v, u = np.nonzero(near)
    assert len(u)
    r = probe(scene, frame.camera, (u[0], v[0]), arm=SimulatedArm(cfg, np.random.default_rng(0)),
              tissue=NO_BODY_CHECK, transit="channel")          # the tip's approach alone
    assert r.status == "unreachable", r.reason
    assert np.isnan(r.depth_m) and r.measured_uv is None and np.isnan(r.error_m)
    assert r.gt_depth_m == pytest.approx(frame.depth[v[0], u[0]], abs=5e-4)
    assert r.max_penetration_m <= cfg.safety.max_penetration_m


def test_tissue_beyond_the_probing_range_gives_no_contact(world, mask):
    scene, frame = world
    cfg = load_arm_config().replace(**{"probing.max_range_m": 0.012})
    deep = mask & (frame.depth > 0.02)                 # traceable rays whose tissue lies far beyond 12 mm
    ws = arm_workspace(cfg)
    t = np.arange(cfg.probing.min_depth_m, 0.012, cfg.probing.waypoint_spacing_m)
    v, u = np.nonzero(deep)
    ok = ws.ray_reachable(frame.camera.rays(np.stack([u, v], 1)), t)[:, -3:].all(axis=1)
    assert ok.any()
    r = probe(scene, frame.camera, (u[ok][0], v[ok][0]), arm=SimulatedArm(cfg, np.random.default_rng(0)),
              tissue=NO_BODY_CHECK, transit="channel")          # the tip's range alone
    assert r.status == "no_contact", r.reason
    assert r.max_penetration_m == 0


def test_flaky_sensor_triggers_the_safety_stop(world, mask):
    """A sensor whose contact never confirms (debounce far longer than allowed) must be stopped by the monitor.

    Such a config fails validation, so it is built around it: the monitor is the backstop if the sensor
    misbehaves in ways the config did not foresee.
    """
    import dataclasses

    cfg = load_arm_config()
    bad = dataclasses.replace(cfg, sensor=dataclasses.replace(cfg.sensor, debounce_samples=10_000))
    scene, frame = world
    r = probe(scene, frame.camera, pick(mask, 1, seed=7)[0], arm=SimulatedArm(bad, np.random.default_rng(3)),
              tissue=NO_BODY_CHECK, transit="channel")          # the tip's monitor alone
    assert r.status == "safety_stop" and r.safety_stop == "tip"
    crossing = detect_contact(r.signal_pf, r.tare_pf, cfg.sensor).first_crossing
    assert crossing >= 0
    advanced = path_length_from(r.commanded_tip_m, crossing)[-1]
    assert advanced <= cfg.safety.max_advance_after_crossing_m + 1e-4
    assert r.max_penetration_m <= cfg.safety.max_penetration_m


def test_pixel_outside_the_image_is_a_clear_error(world):
    scene, frame = world
    with pytest.raises(ProbeMDEError, match="outside"):
        probe(scene, frame.camera, (RES + 3, 2), tissue=NO_BODY_CHECK, transit="channel")           # the pixel check alone
    with pytest.raises(ProbeMDEError, match="pixel"):
        probe(scene, frame.camera, (1.0, 2.0, 3.0), tissue=NO_BODY_CHECK, transit="channel")


def test_a_batch_goes_on_past_a_probe_the_arm_model_refuses_when_asked_to(world, mask, cfg):
    scene, frame = world
    good = pick(mask, 2, seed=9)
    batch = np.array([good[0], (RES + 3, 2), good[1]], dtype=np.float64)     # the middle one lies outside the image
    arms = [SimulatedArm(cfg, np.random.default_rng(4))]
    refused, probed = [], []
    # the batch's error handling alone: no tube-body check
    results = probe_batch(arms, scene, frame.camera, batch, np.random.default_rng(4), NO_BODY_CHECK,
                          ProbePolicy(order="given"), on_result=lambda i, k, r: probed.append((i, k)),
                          on_error=lambda i, e: refused.append((i, e)))
    assert [i for i, _ in refused] == [1] and "outside" in str(refused[0][1])
    assert results[1] is None and [r.status for r in (results[0], results[2])] == ["contact", "contact"]
    assert probed == [(0, 0), (2, 0)]                 # as each probe ended, with the arm that probed it
    with pytest.raises(ProbeMDEError, match="outside"):                     # the benchmark's sensor: raised
        probe_batch([SimulatedArm(cfg, np.random.default_rng(4))], scene, frame.camera, batch,
                    np.random.default_rng(4), NO_BODY_CHECK, ProbePolicy(order="given"))


def test_touch_callable_reports_measurements_and_failures(world, mask, cfg):
    scene, frame = world
    touch = ArmTouch(scene, frame.camera, cfg, np.random.default_rng(4), tissue=NO_BODY_CHECK)   # rows, not the body
    good = pick(mask, 1, seed=9)[0]
    out = touch(np.array([good]))
    assert out.shape == (1, 3) and np.isfinite(out).all()
    assert abs(out[0, 0] - good[0]) < 1.5 and abs(out[0, 2] - frame.depth[good[1], good[0]]) < 0.004
    v, u = np.nonzero(~mask & np.isfinite(frame.depth))
    chosen = np.linspace(0, len(u) - 1, 3).astype(int)
    rows = touch(np.stack([u[chosen], v[chosen]], axis=1))
    assert rows.shape == (3, 3) and np.isnan(rows).all(axis=1).any()   # pixels outside the mask fail: NaN rows
    assert len(touch.results) == 1 + len(chosen)
    for row, r in zip(rows, touch.results[1:]):
        made_contact = r.status == "contact" and frame.camera.contains(np.array([r.measured_uv]))[0]
        assert np.isfinite(row).all() == made_contact


@pytest.fixture(scope="module")
def arm_masks(world):
    scene, frame = world
    return [reachability_mask(frame.camera, frame.depth, c) for c in load_arm_configs()]


def test_two_arms_reach_more_of_the_image_than_one(world, mask, arm_masks):
    scene, frame = world
    right, left = arm_masks
    np.testing.assert_array_equal(right, mask)                    # the right arm alone: as before
    both = reachability_mask(frame.camera, frame.depth, load_arm_configs())
    np.testing.assert_array_equal(both, right | left)
    np.testing.assert_array_equal(reachability_mask(frame.camera, frame.depth), both)   # default: every arm
    assert both.sum() > right.sum() and both.sum() > left.sum()
    assert (left & ~right).any() and (right & ~left).any()
    # mirror image: the left arm reaches the left side of the image (u < cx) more than the right arm does
    cols = np.arange(RES)[None, :] < frame.camera.cx
    assert (left & cols).sum() > (right & cols).sum() and (right & ~cols).sum() > (left & ~cols).sum()


def test_each_pixel_is_assigned_to_an_arm_that_reaches_it(world, arm_masks):
    scene, frame = world
    right, left = arm_masks
    cfgs = load_arm_configs()
    seen = DepthMapTissue(frame.camera, frame.depth)       # the masks check the tube bodies in this tissue
    for only, arm in ((right & ~left, 0), (left & ~right, 1)):
        v, u = np.nonzero(only)
        px = np.stack([u, v], 1)
        np.testing.assert_array_equal(assign_arms(frame.camera, px, cfgs, frame.depth[v, u], tissue=seen), arm)
        np.testing.assert_array_equal(assign_arms(frame.camera, px, cfgs, tissue=seen), arm)   # depth from the map
    # without the body check, from the ray alone, nearly always the arm whose run covers the surface
    right0, left0 = [reachability_mask(frame.camera, frame.depth, c, body=False) for c in cfgs]
    for only, arm in ((right0 & ~left0, 0), (left0 & ~right0, 1)):
        v, u = np.nonzero(only)
        assert (assign_arms(frame.camera, np.stack([u, v], 1), cfgs, tissue=NO_BODY_CHECK) == arm).mean() > 0.9
    v, u = np.nonzero(right | left)
    k = assign_arms(frame.camera, np.stack([u, v], 1), cfgs, frame.depth[v, u], tissue=seen)
    assert np.stack([right[v, u], left[v, u]])[k, np.arange(len(u))].all()
    # a ray no arm reaches (far outside this image's field of view) goes to the first arm, to fail there
    far = np.array([[-2000.0, 20.0], [2000.0, 20.0]])
    np.testing.assert_array_equal(assign_arms(frame.camera, far, cfgs, tissue=NO_BODY_CHECK), 0)   # no body to check


def test_a_pixel_only_the_left_arm_reaches_is_probed_by_the_left_arm(world, arm_masks):
    scene, frame = world
    right, left = arm_masks
    only_left = pick(left & ~right, 1, seed=3)[0]
    only_right = pick(right & ~left, 1, seed=3)[0]
    touch = ArmTouch(scene, frame.camera, rng=np.random.default_rng(5))          # default: both arms
    assert [a.cfg.name for a in touch.arms] == ["right", "left"]
    touch.see(frame.depth, None)                    # the masks' tissue: each pixel goes to the arm whose body clears it
    rows = touch(np.array([only_left, only_right]))
    assert np.isfinite(rows).all(), [r.reason for r in touch.results]
    by_pixel = {tuple(int(x) for x in r.pixel): r for r in touch.results}
    assert by_pixel[only_left].arm == "left" and by_pixel[only_right].arm == "right"
    assert by_pixel[only_left].to_json()["arm"] == "left"
    assert abs(rows[0, 2] - frame.depth[only_left[1], only_left[0]]) < 0.004
    assert touch.simulated_s == pytest.approx(sum(r.duration_s for r in touch.results))
    # the left arm alone fails on a pixel only the right arm's ray reaches; reported unreachable, not as a contact
    right0, left0 = [reachability_mask(frame.camera, frame.depth, c, body=False) for c in load_arm_configs()]
    alone = ArmTouch(scene, frame.camera, load_arm_config("arm_left.yaml"), np.random.default_rng(5),
                     tissue=NO_BODY_CHECK)                    # which arm probes, from the ray alone
    assert np.isnan(alone(np.array(pick(right0 & ~left0, 1, seed=3)))).all() and alone.results[0].arm == "left"
    assert alone.results[0].status == "unreachable"


def test_travel_order_is_per_arm_and_given_order_is_kept(world, arm_masks):
    scene, frame = world
    right, left = arm_masks
    px = np.array(pick(left & ~right, 3, seed=1) + pick(right & ~left, 3, seed=1))[[0, 3, 1, 4, 2, 5]]
    travel = ArmTouch(scene, frame.camera, rng=np.random.default_rng(0))
    travel.see(frame.depth, None)
    assigned = travel.assign(px)
    np.testing.assert_array_equal(assigned, [1, 0, 1, 0, 1, 0])
    order = travel.visiting_order(px)
    assert sorted(order.tolist()) == list(range(6))
    assert (assigned[order[:3]] == 0).all() and (assigned[order[3:]] == 1).all()    # the right arm first, then left
    given = ArmTouch(scene, frame.camera, policy=ProbePolicy(order="given"), rng=np.random.default_rng(0),
                     tissue=NO_BODY_CHECK)                    # the order alone
    np.testing.assert_array_equal(given.visiting_order(px), np.arange(6))


def test_the_standoff_approach_starts_the_trace_near_the_predicted_surface(world, arm_masks):
    """With a depth map seen, the slow trace starts probing.standoff_m in front of it: less simulated time for the
    same contact; a map far too deep makes the tubes feel tissue on the way, and the target is probed again from
    the ray's start (both durations count)."""
    scene, frame = world
    right, left = arm_masks
    px = np.array(pick(right | left, 4, seed=2), dtype=np.float64)
    runs = {}
    for approach, depth in (("ray", frame.depth), ("standoff", frame.depth), ("standoff", 3.0 * frame.depth)):
        touch = ArmTouch(scene, frame.camera, rng=np.random.default_rng(4), policy=ProbePolicy(approach=approach))
        touch.see(depth, None)
        rows = touch(px)
        runs[approach, float(depth.mean())] = (rows, touch)
    (ray_rows, ray), (near_rows, near), (deep_rows, deep) = runs.values()
    ok = np.isfinite(ray_rows).all(1) & np.isfinite(near_rows).all(1)
    assert ok.sum() >= 2
    np.testing.assert_allclose(near_rows[ok, 2], ray_rows[ok, 2], atol=1e-3)          # the same surface
    assert near.simulated_s < ray.simulated_s
    assert deep.simulated_s > ray.simulated_s                                         # the wasted approaches
    assert np.isfinite(deep_rows).all(1).sum() >= ok.sum() - 1                        # the retry still touches
    with pytest.raises(ProbeMDEError, match="approach must be one of standoff, ray"):
        ProbePolicy(approach="fast")


def test_direct_transit_moves_from_probe_to_probe_without_the_channel_in_less_simulated_time(world, arm_masks):
    """Transit 'direct': the arm parks where each trace began and reaches the next start by a partial retraction
    and one joint-space line where that is clear of the seen tissue: the same surface in less simulated time."""
    scene, frame = world
    right, left = arm_masks
    px = np.array(pick(right | left, 8, seed=7), dtype=np.float64)
    runs = {}
    for transit in ("channel", "direct"):
        touch = ArmTouch(scene, frame.camera, rng=np.random.default_rng(8), policy=ProbePolicy(transit=transit))
        touch.see(frame.depth, None)
        runs[transit] = (touch(px), touch)
    (rows, channel), (direct_rows, direct) = runs["channel"], runs["direct"]
    assert all(arm.parked is None for arm in channel.arms)
    assert any(arm.parked is not None and arm.parked[[1, 3]].max() > 0 for arm in direct.arms)
    starts = [r.actuators[0] for r in direct.results if len(r.actuators)]
    assert any(max(a[1], a[3]) > 0 for a in starts)       # some probe started outside the channel
    ok = np.isfinite(rows).all(1) & np.isfinite(direct_rows).all(1)
    assert ok.sum() >= 4
    np.testing.assert_allclose(direct_rows[ok, 2], rows[ok, 2], atol=1e-3)             # the same surface
    assert direct.simulated_s < 0.9 * channel.simulated_s
    assert max(r.max_body_penetration_m for r in direct.results) <= load_arm_config().safety.max_body_penetration_m
    with pytest.raises(ProbeMDEError, match="transit must be one of channel, direct"):
        ProbePolicy(transit="teleport")


def test_every_name_the_arm_package_exports_resolves_to_what_its_module_defines():
    import importlib

    import probemde_core.arm as arm
    for name in arm.__all__:
        value = getattr(arm, name)
        home = importlib.import_module(value.__module__) if hasattr(value, "__module__") else arm
        assert getattr(home, name) is value, name
