"""`probemde benchmark --probe arm`: the simulated arm supplies touched depths; failures count in the budget."""
import itertools

import numpy as np
import pytest

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.body import NO_BODY_CHECK
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.kinematics import arm_kinematics
from probemde_core.arm.ordering import start_poses, travel_order
from probemde_core.arm.policy import ProbePolicy
from probemde_core.arm.probe import SAFETY_STOPS, STATUSES
from probemde_core.arm.workspace import arm_workspace, reachability_mask
from probemde_core.sensing.arm_sensor import ArmSensor
from probemde_core.config import split_seed_ranges
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError

from helpers import tiny_ensemble

SEED = split_seed_ranges()["test"][0] + 3


def test_arm_touches_reachable_pixels_with_measured_depths(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    # the tiny random ensemble's spread is no uncertainty: its tube bodies are checked against its mean alone
    # (safety.body_margin_std 0), so what is measured here is the touches, not a margin
    cfgs = [c.replace(**{"safety.body_margin_std": 0.0}) for c in load_arm_configs()]
    arm = ArmSensor(cfgs, seed=1, mask_from="ground_truth")
    planners = {"random": bm.make_planner("random")}
    scene = bm.run_scene(ens, SEED, planners, iterations=2, per_iteration=5, world=arm, keep_arrays=True)
    run = scene.runs["random"]
    assert run.probes == [0, 5, 10], "every probe counts against the budget, failed or not"
    frame = arm.render(SEED, 64, 64)
    reachable = arm.allowed(frame)
    px = np.concatenate(run.pixels)
    assert reachable[px[:, 1], px[:, 0]].all(), "planners choose only pixels the arm can reach"
    assert len(run.sparse_points) + sum(run.failed_touches) == 10
    assert len(run.sparse_points) >= 7, "most reachable probes make contact"
    gt = frame.depth[np.rint(run.sparse_points[:, 1]).astype(int), np.rint(run.sparse_points[:, 0]).astype(int)]
    err = run.sparse_points[:, 2] - gt
    assert np.nanmedian(np.abs(err)) < 3e-3, "measured depths are close to the truth"
    assert not np.allclose(err, 0), "but they are measurements, not the ground truth itself"


def test_arm_planning_from_predicted_depth_with_retries_counts_attempts_and_contacts(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    arm = ArmSensor(seed=1)                                   # reach judged in each predicted depth
    planners = {"random": bm.make_planner("random")}
    scene = bm.run_scene(ens, SEED, planners, iterations=2, per_iteration=4, world=arm, retries=2)
    run = scene.runs["random"]
    assert run.contacts[0] == 0 and run.contacts[-1] == len(run.sparse_points)
    assert all(b >= a for a, b in zip(run.probes, run.probes[1:]))
    for it in (1, 2):                                        # each iteration: 4 targets plus replacements
        new_attempts = run.probes[it] - run.probes[it - 1]
        new_contacts = run.contacts[it] - run.contacts[it - 1]
        assert 4 <= new_attempts <= 4 * 3 and new_attempts - new_contacts == run.failed_touches[it - 1]
        assert new_contacts == 4 or new_attempts > 4         # a short iteration had its failures re-planned
    # every attempt is accounted for by how it ended; contacts are the outcome 'contact' (one may land outside the
    # image and give no depth, so at least as many as the contacts kept)
    assert sum(run.outcomes.values()) == run.probes[-1] and set(run.outcomes) <= set(STATUSES)
    assert run.outcomes.get("contact", 0) >= run.contacts[-1]
    assert sum(run.outcomes.values()) - run.outcomes.get("contact", 0) <= sum(run.failed_touches)
    # and every safety stop by what it prevented
    assert sum(run.safety_stops.values()) == run.outcomes.get("safety_stop", 0)
    assert set(run.safety_stops) <= set(SAFETY_STOPS)
    other = ArmSensor(seed=1)                                 # a fresh arm per strategy: same seed, same draws
    again = bm.run_scene(ens, SEED, planners, iterations=2, per_iteration=4, world=other, retries=2)
    np.testing.assert_array_equal(again.runs["random"].sparse_points, run.sparse_points)


def _ik_reaches(frame, pixels, cfgs):
    """Per pixel (n, 2): does some arm's inverse kinematics put its tip on the ray at the surface and at the depth
    margin either side of it? IK by the arm's own solver from the workspace table's seeds, nothing of the mask."""
    px = np.asarray(pixels)
    rays = frame.camera.rays(px.astype(np.float64))
    t_surface = np.asarray(frame.depth, dtype=np.float64)[px[:, 1], px[:, 0]] / rays[:, 2]
    ok = np.zeros(len(px), dtype=bool)
    for cfg in cfgs:
        margin = cfg.reachability.depth_margin_m
        solved = []
        for t in (t_surface - margin, t_surface, t_surface + margin):
            points = rays * t[:, None]
            solved.append(arm_kinematics(cfg).solve(points, arm_workspace(cfg).seed_candidates(points, 8)).success)
        ok |= np.all(solved, axis=0)
    return ok


def test_the_reach_mask_agrees_with_inverse_kinematics_pixel_by_pixel():
    """The ground-truth reach mask against per-pixel IK on a random sample of the scene's pixels: a pixel in the mask
    has an arm that reaches its surface point (and the margin either side); one no arm's IK reaches is not in it."""
    cfgs = load_arm_configs()
    arm = ArmSensor(cfgs, seed=1, mask_from="ground_truth")
    frame = arm.render(SEED, 64, 64)
    mask = arm.allowed(frame)
    rng = np.random.default_rng(4)
    inside = np.argwhere(mask)[:, ::-1]
    px = np.concatenate([inside[rng.choice(len(inside), 6, replace=False)],
                         rng.integers(0, 64, size=(10, 2))])                       # (u, v)
    reached = _ik_reaches(frame, px, cfgs)
    in_mask = mask[px[:, 1], px[:, 0]]
    assert in_mask.sum() >= 6 and (~reached).sum() >= 3, "both kinds of pixel are in the sample"
    assert np.all(reached[in_mask]), f"in the mask but no IK reach: {px[in_mask & ~reached].tolist()}"
    assert not np.any(in_mask[~reached]), f"IK reaches none, yet in the mask: {px[~reached & in_mask].tolist()}"


def test_depths_no_arm_can_touch_give_an_empty_reach_mask():
    cfgs = load_arm_configs()
    frame = ArmSensor(cfgs, seed=1).render(SEED, 32, 32)
    max_range = min(c.probing.max_range_m for c in cfgs)
    min_depth = max(c.probing.min_depth_m for c in cfgs)
    full = reachability_mask(frame.camera, np.asarray(frame.depth, dtype=np.float64), cfgs)
    assert full.any()
    for depth in (1.5 * max_range, 0.5 * min_depth, 0.0, -0.02, np.nan):          # beyond range, before the start
        flat = np.full(full.shape, depth)
        assert not reachability_mask(frame.camera, flat, cfgs).any(), depth


class _Prediction:
    """A hand-built prediction: the depth and variance a planner would be given."""

    def __init__(self, depth, variance):
        self.depth, self.variance = depth, variance


def test_a_reach_margin_keeps_every_target_reachable_in_the_shallower_prediction_too():
    with pytest.raises(ProbeMDEError, match="reach_margin_std = -1.0 is not a finite number"):
        ProbePolicy(reach_margin_std=-1.0)
    arm = ArmSensor(seed=1, policy=ProbePolicy(reach_margin_std=1.0))
    frame = arm.render(SEED, 64, 64)
    depth = np.asarray(frame.depth, dtype=np.float32)
    mean_only = ArmSensor(seed=1).allowed(frame)
    no_spread = _Prediction(depth, np.zeros_like(depth))
    base = mean_only(no_spread)
    assert base[:, :32].any() and base[:, 32:].any()
    # zero variance: one std shallower is the same depth, so the margin changes nothing
    np.testing.assert_array_equal(arm.allowed(frame)(no_spread), base)
    # a std of twice the depth: one std shallower lies behind the camera, where no arm reaches
    assert not arm.allowed(frame)(_Prediction(depth, (2.0 * depth) ** 2)).any()
    # ... on the right half only: the right half goes, the left keeps at most what it had (the body check sees the
    # whole shallower surface, so the left half may lose pixels too)
    var = np.zeros_like(depth)
    var[:, 32:] = (2.0 * depth[:, 32:]) ** 2
    split = arm.allowed(frame)(_Prediction(depth, var))
    assert not split[:, 32:].any() and not np.any(split[:, :32] & ~base[:, :32])
    # the margin counts in standard deviations: 2 std of U is 1 std of 4 U
    var = np.full_like(depth, (2e-3) ** 2)
    two_std = ArmSensor(seed=1, policy=ProbePolicy(reach_margin_std=2.0)).allowed(frame)(_Prediction(depth, var))
    np.testing.assert_array_equal(two_std, arm.allowed(frame)(_Prediction(depth, 4.0 * var)))
    assert two_std.sum() < base.sum() and not np.any(two_std & ~base)


def test_planners_choose_inside_the_margin_mask_of_the_first_prediction():
    ens = Ensemble.load("noise_aware", precision="fp32")      # the tiny test ensemble's depth is out of reach
    arm = ArmSensor(seed=1, policy=ProbePolicy(reach_margin_std=1.0))
    frame = arm.render(SEED, 64, 64)
    prediction = ens.predict(frame.rgb, np.zeros((0, 3)), gradient=False)
    allowed = arm.allowed(frame)(prediction)
    assert 4 <= allowed.sum() < ArmSensor(seed=1).allowed(frame)(prediction).sum()
    scene = bm.run_scene(ens, SEED, {"random": bm.make_planner("random")}, iterations=1, per_iteration=4,
                         world=arm, keep_arrays=True)
    px = scene.runs["random"].pixels[0]
    assert allowed[px[:, 1], px[:, 0]].all(), "the first targets lie in the stricter mask of the first prediction"


def test_safety_stops_of_a_trained_ensemble_are_counted_by_what_they_prevented():
    # the tiny test ensemble's depth keeps the tube bodies clear; the shipped arm-touch ensemble's does not on this
    # scene (validation: about a third of the arm's attempts end in a body stop), so the counts are not vacuous
    # the check against its mean alone (safety.body_margin_std 0): the counts are under test, not the margin, which
    # with this ensemble's spread refuses nearly every target
    ens = Ensemble.load("noise_aware", precision="fp32")
    seed = split_seed_ranges()["test"][0] + 1
    cfgs = [c.replace(**{"safety.body_margin_std": 0.0}) for c in load_arm_configs()]
    scene = bm.run_scene(ens, seed, {"random": bm.make_planner("random")}, iterations=2, per_iteration=4,
                         world=ArmSensor(cfgs, seed=1), retries=2)
    run = scene.runs["random"]
    assert run.outcomes.get("safety_stop", 0) >= 3, run.outcomes
    assert sum(run.safety_stops.values()) == run.outcomes["safety_stop"]
    assert set(run.safety_stops) <= set(SAFETY_STOPS) and run.safety_stops.get("body", 0) >= 1
    assert sum(run.outcomes.values()) == run.probes[-1], "every stop is an attempt in the budget"
    assert run.contacts[-1] == len(run.sparse_points) >= 4


def test_simulated_probing_seconds_are_recorded_and_the_travel_order_keeps_the_targets(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    planners = {"random": bm.make_planner("random")}
    runs = {}
    for order in ("given", "travel"):
        world = ArmSensor(seed=1, mask_from="ground_truth", policy=ProbePolicy(order=order))
        runs[order] = bm.run_scene(ens, SEED, planners, iterations=1, per_iteration=5, world=world).runs["random"]
    for run in runs.values():
        assert len(run.probing_s) == len(run.metrics) and run.probing_s[0] == 0.0 and run.probing_s[1] > 0
    # the same targets either way (the planner's rng is the same); only the visiting order differs
    np.testing.assert_array_equal(runs["given"].pixels[0], runs["travel"].pixels[0])


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _rotation_s(a, b, cfg):
    """Both tube rotations (actuators 0 and 2), the short way round, at the rotation speed."""
    return sum(abs(float(_wrap(b[j] - a[j]))) for j in (0, 2)) / cfg.speeds.rotation_rad_s


def _line_s(a, b, tip_a, tip_b, cfg):
    """A joint-space line: its slowest joint, or the tip's straight distance at approach speed."""
    sp = cfg.speeds
    joints = max(abs(float(_wrap(b[0] - a[0]))) / sp.rotation_rad_s, abs(float(_wrap(b[2] - a[2]))) / sp.rotation_rad_s,
                 abs(b[1] - a[1]) / sp.translation_m_s, abs(b[3] - a[3]) / sp.translation_m_s)
    return max(joints, float(np.linalg.norm(np.asarray(tip_b) - np.asarray(tip_a))) / sp.approach_speed_m_s)


def _tour_costs(pose, tip, points, seeds, cfg, transit):
    """first[i] and between[i, j] (s) as arm.ordering's docstring defines them, each move at its cheapest pair of
    candidate actuators, written out loop by loop."""
    n, k = seeds.shape[:2]
    retracted = max(pose[1], pose[3]) <= 0.0
    first, between = np.zeros(n), np.zeros((n, n))
    for i in range(n):
        if transit == "channel":
            first[i] = min(_rotation_s(pose, seeds[i, c], cfg) for c in range(k))
        elif retracted:            # out of the channel: turn, then extend
            first[i] = min(_rotation_s(pose, seeds[i, c], cfg) + max(seeds[i, c, 1], seeds[i, c, 3])
                           / cfg.speeds.translation_m_s for c in range(k))
        else:
            first[i] = min(_line_s(pose, seeds[i, c], tip, points[i], cfg) for c in range(k))
        for j in range(n):
            if transit == "channel":
                between[i, j] = min(_rotation_s(seeds[i, c], seeds[j, e], cfg) for c in range(k) for e in range(k))
            else:
                between[i, j] = min(_line_s(seeds[i, c], seeds[j, e], points[i], points[j], cfg)
                                    for c in range(k) for e in range(k))
    return first, between


@pytest.mark.parametrize("transit", ["channel", "direct"])
def test_travel_order_visits_arm_by_arm_each_in_the_cheapest_of_all_tours(transit):
    """Against an exhaustive search, in the test, over every order of each arm's targets."""
    world = ArmSensor(seed=1, mask_from="ground_truth", policy=ProbePolicy(order="travel", transit=transit))
    frame = world.render(SEED, 64, 64)
    travel = world.toucher(frame, "random")
    travel.tissue = NO_BODY_CHECK                            # nothing seen: no standoff, starts from the rays alone
    reachable = np.argwhere(world.allowed(frame))[:, ::-1]
    px = reachable[np.random.default_rng(2).choice(len(reachable), 8, replace=False)].astype(np.float64)
    order, assigned = travel.visiting_order(px), travel.assign(px)
    assert sorted(order.tolist()) == list(range(len(px)))
    assert np.all(np.diff(assigned[order]) >= 0), "arm by arm, the right arm first"
    sizes = np.bincount(assigned, minlength=len(travel.arms))
    assert sizes.max() >= 3 and sizes.max() <= 7, sizes                          # orders to choose among, exact
    for k, arm in enumerate(travel.arms):
        mine = np.nonzero(assigned == k)[0]
        if len(mine) < 2:
            continue
        points, seeds = start_poses(arm.ws, travel.camera, px[mine], arm.cfg)
        assert np.isfinite(seeds).all()
        pose = arm.pose()
        first, between = _tour_costs(pose, arm.nominal_tip(pose)[0], points, seeds, arm.cfg, transit)

        def cost(tour):
            return first[tour[0]] + sum(between[a, b] for a, b in zip(tour, tour[1:]))

        best = min(cost(t) for t in itertools.permutations(range(len(mine))))
        chosen = [int(np.nonzero(mine == i)[0][0]) for i in order[assigned[order] == k]]
        worst = max(cost(t) for t in itertools.permutations(range(len(mine))))
        assert cost(chosen) == pytest.approx(best, rel=1e-9), (transit, k, chosen, cost(chosen), best)
        assert worst > best * 1.01, "the tours differ: the order matters"
    given = ArmSensor(seed=1, mask_from="ground_truth", policy=ProbePolicy(order="given")).toucher(frame, "random")
    given.tissue = NO_BODY_CHECK
    np.testing.assert_array_equal(given.visiting_order(px), np.arange(len(px)))


def test_travel_order_of_hand_built_targets():
    cfg = load_arm_configs()[0]
    assert cfg.speeds.rotation_rad_s == 1.0, "the expected tours below count radians as seconds"
    # channel: only the two rotations count, the short way round. From rotation 0: C (1, 1) costs 2, A (3, 3) 6;
    # A -> B (-3, -3) is 2 (2 pi - 6) = 0.57 the short way round, not 12. Best: C, A, B = 2 + 4 + 0.57
    rot = np.array([[3.0, 3.0], [-3.0, -3.0], [1.0, 1.0]])
    seeds = np.stack([rot[:, 0], np.full(3, 0.01), rot[:, 1], np.full(3, 0.01)], axis=1)[:, None, :]
    points = np.zeros((3, 3))
    home = np.zeros(4)
    assert travel_order(home, np.zeros(3), points, seeds, cfg, "channel").tolist() == [2, 0, 1]
    # an unreachable target (NaN start) comes last whatever its place
    nan_first = np.concatenate([np.full((1, 1, 4), np.nan), seeds])
    assert travel_order(home, np.zeros(3), np.zeros((4, 3)), nan_first, cfg, "channel").tolist() == [3, 1, 2, 0]
    # direct, from an extended pose: the joints do not move (every start has the pose's actuators), so the tour is
    # the tip's shortest path: from x = -1 cm through 0, 1, 2, 3 cm
    pose = np.array([0.0, 0.02, 0.0, 0.02])
    xs = np.array([0.0, 0.03, 0.01, 0.02])
    points = np.stack([xs, np.zeros(4), np.full(4, 0.05)], axis=1)
    same = np.tile(pose, (4, 1, 1))
    tip = np.array([-0.01, 0.0, 0.05])
    assert travel_order(pose, tip, points, same, cfg, "direct").tolist() == [0, 2, 3, 1]


def test_gain_stop_ends_a_strategy_early_and_repeats_its_last_entry(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    planners = {"random": bm.make_planner("random")}
    world = ArmSensor(seed=1, mask_from="ground_truth")
    # no fall of U_total per second is this large: the strategy stops after its first iteration
    scene = bm.run_scene(ens, SEED, planners, iterations=3, per_iteration=3, world=world, min_gain_m2_per_s=1.0)
    run = scene.runs["random"]
    assert run.stop_reason == "gain" and run.stopped_at == 1
    assert len(run.metrics) == len(run.probing_s) == len(run.u_total) == 4, "every entry of the budget is there"
    assert run.probes[1:] == [3, 3, 3] and run.metrics[1] == run.metrics[3]
    assert run.probing_s[1] > 0 and run.probing_s[1:] == [run.probing_s[1]] * 3, "no probing after the stop"
    assert len(run.planning_s) == 1, "a skipped iteration plans nothing"
    with pytest.raises(ProbeMDEError, match="probing times"):
        bm.run_scene(ens, SEED, planners, iterations=2, per_iteration=3, min_gain_m2_per_s=1.0)   # exact touches


def test_scenes_in_two_processes_give_the_numbers_of_one_process(tmp_path):
    """--jobs: forked workers inherit the ensemble, planners and arm world; each scene's results (touches, metrics,
    how the probes ended) equal a one-process, one-thread run's, in seed order."""
    import torch
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    seeds = [SEED, SEED + 1, SEED + 2]
    kw = dict(iterations=2, per_iteration=3, strategies=["random", "lookahead"], retries=1,
              planner_config={"lookahead": {"candidates": 4}})
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        one = bm.run_benchmark(ens, seeds, world=ArmSensor(seed=1), **kw)
    finally:
        torch.set_num_threads(threads)
    two = bm.run_benchmark(ens, seeds, world=ArmSensor(seed=1), jobs=2, **kw)
    assert [s.seed for s in two.scenes] == seeds and two.config["jobs"] == 2
    for a, b in zip(one.scenes, two.scenes):
        for n in kw["strategies"]:
            ra, rb = a.runs[n], b.runs[n]
            np.testing.assert_array_equal(ra.sparse_points, rb.sparse_points)
            assert ra.metrics == rb.metrics and ra.probes == rb.probes and ra.outcomes == rb.outcomes
            assert ra.probing_s == rb.probing_s and ra.u_total == rb.u_total
    assert sum(len(s.runs["random"].sparse_points) for s in two.scenes) > 0, "the arm touched something"

