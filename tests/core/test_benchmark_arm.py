"""`probemde benchmark --probe arm`: the simulated arm supplies touched depths; failures count in the budget."""
import numpy as np
import pytest

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.body import NO_BODY_CHECK
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.ordering import start_poses, travel_order
from probemde_core.arm.probe import SAFETY_STOPS, STATUSES
from probemde_core.arm.workspace import reachability_mask
from probemde_core.sensing.arm_sensor import ArmWorld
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
    arm = ArmWorld(cfgs, seed=1, mask_from="ground_truth")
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
    arm = ArmWorld(seed=1)                                   # reach judged in each predicted depth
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
    other = ArmWorld(seed=1)                                 # a fresh arm per strategy: same seed, same draws
    again = bm.run_scene(ens, SEED, planners, iterations=2, per_iteration=4, world=other, retries=2)
    np.testing.assert_array_equal(again.runs["random"].sparse_points, run.sparse_points)


def test_a_reach_margin_keeps_every_target_reachable_in_the_shallower_prediction_too():
    ens = Ensemble.load("noise_aware", precision="fp32")      # the tiny test ensemble's depth is out of reach
    with pytest.raises(ProbeMDEError, match="margin_std must be >= 0"):
        ArmWorld(margin_std=-1.0)
    arm = ArmWorld(seed=1, margin_std=1.0)
    frame = arm.render(SEED, 64, 64)
    prediction = ens.predict(frame.rgb, np.zeros((0, 3)), gradient=False)
    mean_only = ArmWorld(seed=1).allowed(frame)(prediction)
    shallower = prediction.depth - np.sqrt(prediction.variance)
    expected = mean_only & reachability_mask(frame.camera, shallower.astype(np.float64))
    np.testing.assert_array_equal(arm.allowed(frame)(prediction), expected)
    assert expected.sum() < mean_only.sum()
    scene = bm.run_scene(ens, SEED, {"random": bm.make_planner("random")}, iterations=1, per_iteration=4,
                         world=arm, keep_arrays=True)
    px = scene.runs["random"].pixels[0]
    assert expected[px[:, 1], px[:, 0]].all(), "the first targets lie in the stricter mask of the first prediction"


def test_safety_stops_of_a_trained_ensemble_are_counted_by_what_they_prevented():
    # the tiny test ensemble's depth keeps the tube bodies clear; the shipped arm-touch ensemble's does not on this
    # scene (validation: about a third of the arm's attempts end in a body stop), so the counts are not vacuous
    # the check against its mean alone (safety.body_margin_std 0): the counts are under test, not the margin, which
    # with this ensemble's spread refuses nearly every target
    ens = Ensemble.load("noise_aware", precision="fp32")
    seed = split_seed_ranges()["test"][0] + 1
    cfgs = [c.replace(**{"safety.body_margin_std": 0.0}) for c in load_arm_configs()]
    scene = bm.run_scene(ens, seed, {"random": bm.make_planner("random")}, iterations=2, per_iteration=4,
                         world=ArmWorld(cfgs, seed=1), retries=2)
    run = scene.runs["random"]
    assert run.outcomes.get("safety_stop", 0) >= 3, run.outcomes
    assert sum(run.safety_stops.values()) == run.outcomes["safety_stop"]
    assert set(run.safety_stops) <= set(SAFETY_STOPS) and run.safety_stops.get("body", 0) >= 1
    assert sum(run.outcomes.values()) == run.probes[-1], "every stop is an attempt in the budget"
    assert run.contacts[-1] == len(run.sparse_points) >= 4


def test_simulated_probing_seconds_are_recorded_and_travel_order_visits_arm_by_arm_least_motion_first(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    planners = {"random": bm.make_planner("random")}
    runs, touchers = {}, {}
    for order in ("given", "travel"):
        world = ArmWorld(seed=1, mask_from="ground_truth", order=order)
        runs[order] = bm.run_scene(ens, SEED, planners, iterations=1, per_iteration=5, world=world).runs["random"]
        frame = world.render(SEED, 64, 64)
        touchers[order] = world.toucher(frame, "random")
        touchers[order].tissue = NO_BODY_CHECK       # nothing seen: the order from the rays alone
    for run in runs.values():
        assert len(run.probing_s) == len(run.metrics) and run.probing_s[0] == 0.0 and run.probing_s[1] > 0
    # the same targets either way (the planner's rng is the same); each order is a permutation of them
    np.testing.assert_array_equal(runs["given"].pixels[0], runs["travel"].pixels[0])
    px = runs["given"].pixels[0]
    travel = touchers["travel"]
    order, assigned = travel.visiting_order(px), travel.assign(px)
    assert sorted(order.tolist()) == list(range(len(px)))
    assert np.all(np.diff(assigned[order]) >= 0), "arm by arm, the right arm first"
    for k, arm in enumerate(travel.arms):                    # each arm's targets: least motion first
        mine = np.nonzero(assigned == k)[0]
        points, seeds = start_poses(arm.ws, travel.camera, px[mine], arm.cfg)    # nothing seen: no standoff
        pose = arm.pose()
        expected = travel_order(pose, arm.nominal_tip(pose)[0], points, seeds, arm.cfg, travel.transit)
        np.testing.assert_array_equal(order[assigned[order] == k], mine[expected])
    np.testing.assert_array_equal(touchers["given"].visiting_order(px), np.arange(len(px)))


def test_gain_stop_ends_a_strategy_early_and_repeats_its_last_entry(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "w", (64, 64)))
    planners = {"random": bm.make_planner("random")}
    world = ArmWorld(seed=1, mask_from="ground_truth")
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
        one = bm.run_benchmark(ens, seeds, world=ArmWorld(seed=1), **kw)
    finally:
        torch.set_num_threads(threads)
    two = bm.run_benchmark(ens, seeds, world=ArmWorld(seed=1), jobs=2, **kw)
    assert [s.seed for s in two.scenes] == seeds and two.config["jobs"] == 2
    for a, b in zip(one.scenes, two.scenes):
        for n in kw["strategies"]:
            ra, rb = a.runs[n], b.runs[n]
            np.testing.assert_array_equal(ra.sparse_points, rb.sparse_points)
            assert ra.metrics == rb.metrics and ra.probes == rb.probes and ra.outcomes == rb.outcomes
            assert ra.probing_s == rb.probing_s and ra.u_total == rb.u_total
    assert sum(len(s.runs["random"].sparse_points) for s in two.scenes) > 0, "the arm touched something"

