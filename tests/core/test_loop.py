"""The probing loop's rules (probemde_core.loop.probing_loop), one test per rule, without ROS or a network."""
import numpy as np
import pytest

from probemde_core.camera import PinholeCamera
from probemde_core.wire.contract import ServerStatus
from probemde_core.errors import ProbeMDEError
from probemde_core.planning.grid import GridPlanner, exhaustive_grid
from probemde_core.loop.live import LiveLoopSettings, PendingPredictions, contacts_on_grid, live_loop
from probemde_core.loop.probing_loop import ProbingLoop
from probemde_core.planning import make_planner
from probemde_core.model.prediction import Prediction

SHAPE = (12, 16)


def prediction(u_total=1e-6, shape=SHAPE, seed=0):
    rng = np.random.default_rng(seed)
    return Prediction(depth=np.full(shape, 0.05), variance=rng.gamma(1.0, 1e-6, shape), u_total=u_total,
                      gradient=rng.normal(0, 1e-4, shape))


def touch_all(targets, depth=0.04, du=0.0):
    """Ideal contacts of every target, optionally landing ``du`` pixels to the right."""
    t = np.asarray(targets, dtype=np.float64)
    return np.column_stack([t[:, 0] + du, t[:, 1], np.full(len(t), depth)])


def make_loop(planner="random", **kw):
    return ProbingLoop(make_planner(planner), SHAPE, np.random.default_rng(0), **kw)


def test_targets_and_landing_pixels_are_probed_and_contacts_join_the_sparse_set():
    loop = make_loop(iterations=2, per_iteration=3)
    t = loop.next_targets(prediction())
    assert t.shape == (3, 2) and loop.awaiting_contacts
    contacts = touch_all(t, du=1.4)                  # lands 1.4 px right: rounds to u + 1
    assert loop.record(contacts) is None and not loop.awaiting_contacts
    for u, v in t:
        assert loop.probed[v, u] and loop.probed[v, min(u + 1, SHAPE[1] - 1)]
    np.testing.assert_array_equal(loop.sparse_points, contacts)
    t2 = loop.next_targets(prediction())
    assert loop.probed[t2[:, 1], t2[:, 0]].all()     # marked on sending, and never chosen twice:
    assert not {tuple(p) for p in t2.tolist()} & {tuple(p) for p in t.tolist()}
    loop.record(touch_all(t2))
    assert loop.next_targets(prediction()) is None and loop.stop_reason == "budget"
    assert loop.attempts == 6 and loop.contacts == 6 and loop.iteration == 2


def test_failed_touches_count_as_attempts_not_contacts_and_are_not_retried_by_default():
    loop = make_loop(iterations=1, per_iteration=4)
    t = loop.next_targets(prediction())
    c = touch_all(t)
    c[1:3, 2] = np.nan                              # two probes found no tissue
    assert loop.record(c) is None
    assert loop.attempts == 4 and loop.contacts == 2 and loop.history[-1].failures == 2
    assert loop.probed[t[:, 1], t[:, 0]].all()       # failed targets are not chosen again


def test_retries_replace_failed_targets_from_the_same_prediction():
    loop = make_loop(iterations=1, per_iteration=4, retries=2)
    t = loop.next_targets(prediction())
    c = touch_all(t)
    c[0, 2] = c[3, 2] = np.nan
    again = loop.record(c)
    assert again.shape == (2, 2)
    assert not {tuple(p) for p in again.tolist()} & {tuple(p) for p in t.tolist()}
    again2 = loop.record(np.zeros((0, 3)))           # both fail again: one more round
    assert again2.shape == (2, 2)
    assert loop.record(touch_all(again2)) is None
    rec = loop.history[-1]
    assert rec.attempts == 8 and len(rec.contacts) == 4 and len(rec.targets) == 3
    assert loop.next_targets(prediction()) is None and loop.stop_reason == "budget"


def test_retries_stop_at_the_attempt_budget():
    loop = make_loop(iterations=1, per_iteration=4, retries=5, budget=5)
    t = loop.next_targets(prediction())
    again = loop.record(np.zeros((0, 3)))
    assert len(t) == 4 and len(again) == 1          # only one attempt left in the budget
    assert loop.record(np.zeros((0, 3))) is None


def test_allowed_mask_is_used_until_too_few_pixels_are_left_then_every_free_pixel():
    allowed = np.zeros(SHAPE, dtype=bool)
    allowed[0, :5] = True                            # 5 allowed pixels, batches of 3
    loop = make_loop(iterations=3, per_iteration=3, allowed=allowed)
    t = loop.next_targets(prediction())
    assert allowed[t[:, 1], t[:, 0]].all() and not loop.history[-1].fallback
    loop.record(touch_all(t))
    t = loop.next_targets(prediction())             # 2 allowed left < 3: plan over all free pixels
    assert loop.history[-1].fallback and len(t) == 3
    loop.record(touch_all(t))


def test_allowed_mask_may_come_from_each_prediction():
    seen = []

    def allowed(pred):
        seen.append(pred)
        return pred.depth < 0.06

    loop = make_loop(iterations=2, per_iteration=2, allowed=allowed)
    p = prediction()
    p.depth[:, 8:] = 0.1                             # right half out of reach
    t = loop.next_targets(p)
    assert (t[:, 0] < 8).all() and seen == [p]


def test_batch_shrinks_to_the_free_pixels_and_the_loop_stops_when_none_are_left():
    loop = ProbingLoop(make_planner("random"), (2, 2), np.random.default_rng(1), iterations=5, per_iteration=3)
    p = prediction(shape=(2, 2))
    t = loop.next_targets(p)
    loop.record(touch_all(t))
    t = loop.next_targets(p)
    assert len(t) == 1                               # 4 pixels: 3 + 1
    loop.record(touch_all(t))
    assert loop.next_targets(p) is None and loop.stop_reason == "exhausted"


def test_epsilon_stops_before_planning():
    loop = make_loop(iterations=5, per_iteration=2, epsilon_m2=1e-6)
    assert loop.next_targets(prediction(u_total=2e-6)) is not None
    loop.record(touch_all(loop.history[-1].pixels))
    assert loop.next_targets(prediction(u_total=1e-6)) is None and loop.stop_reason == "epsilon"
    assert loop.iteration == 1


def test_gain_stop_ends_the_loop_when_u_total_falls_too_slowly_per_second_of_probing():
    loop = make_loop(iterations=5, per_iteration=2, min_gain_m2_per_s=1e-7)
    assert loop.next_targets(prediction(u_total=10e-6), probing_s=0.0) is not None
    loop.record(touch_all(loop.history[-1].pixels))
    # fell 4e-6 m^2 in 20 s: 2e-7 m^2/s, above the threshold: go on
    assert loop.next_targets(prediction(u_total=6e-6), probing_s=20.0) is not None
    loop.record(touch_all(loop.history[-1].pixels))
    # fell 1e-6 in 20 s more: 5e-8 m^2/s, below: stop before planning a third iteration
    assert loop.next_targets(prediction(u_total=5e-6), probing_s=40.0) is None and loop.stop_reason == "gain"
    assert loop.iteration == 2 and loop.gain_m2_per_s == pytest.approx([2e-7, 5e-8])


def test_gain_stop_is_off_by_default_and_rejects_a_negative_threshold():
    loop = make_loop(iterations=2, per_iteration=2)
    loop.next_targets(prediction(u_total=1e-6), probing_s=0.0)
    loop.record(touch_all(loop.history[-1].pixels))
    assert loop.next_targets(prediction(u_total=2e-6), probing_s=10.0) is not None     # U_total rose: no stop
    assert loop.gain_m2_per_s == pytest.approx([-1e-7])
    timed = make_loop(iterations=5, per_iteration=2, min_gain_m2_per_s=1.0)    # any gain is too low
    for probing_s in (0.0, None, 5.0):          # an unknown time (no arm status yet) or one that did not grow
        assert timed.next_targets(prediction(u_total=1e-6), probing_s=probing_s) is not None   # never stops it
        timed.record(touch_all(timed.history[-1].pixels))
    assert timed.next_targets(prediction(u_total=1e-6), probing_s=5.0) is not None
    timed.record(touch_all(timed.history[-1].pixels))
    assert timed.next_targets(prediction(u_total=1e-6), probing_s=9.0) is None and timed.stop_reason == "gain"
    with pytest.raises(ProbeMDEError, match="minimum gain"):
        make_loop(min_gain_m2_per_s=-1.0)


def test_contacts_on_another_image_grid_mark_the_prediction_grid():
    loop = ProbingLoop(make_planner("random"), (8, 8), np.random.default_rng(0), iterations=1, per_iteration=1,
                       image_size=(32, 32))
    loop.next_targets(prediction(shape=(8, 8)))
    loop.record(np.array([[21.5, 6.0, 0.03]]))       # camera grid (32 px) -> (21.5+0.5)/4-0.5 = 5, 6.5/4-0.5 = 1.1
    assert loop.probed[1, 5]
    np.testing.assert_array_equal(loop.sparse_points, [[21.5, 6.0, 0.03]])   # the ensemble's input is unscaled


def test_protocol_errors_name_the_problem():
    loop = make_loop(iterations=1, per_iteration=2)
    with pytest.raises(ProbeMDEError, match="no targets"):
        loop.record(np.zeros((0, 3)))
    t = loop.next_targets(prediction())
    with pytest.raises(ProbeMDEError, match="not recorded"):
        loop.next_targets(prediction())
    with pytest.raises(ProbeMDEError, match="3 contacts recorded for 2 targets"):
        loop.record(np.vstack([touch_all(t), touch_all(t[:1])]))
    assert loop.awaiting_contacts                    # a rejected answer leaves the targets outstanding
    with pytest.raises(ProbeMDEError, match="loop's grid"):
        make_loop().next_targets(prediction(shape=(3, 3)))
    with pytest.raises(ProbeMDEError, match="per_iteration"):
        make_loop(per_iteration=0)


def test_grid_planner_sends_the_grid_in_order_within_its_budget():
    mask = np.zeros(SHAPE, dtype=bool)
    mask[2:10, 3:13] = True
    grid = exhaustive_grid(mask, 20)
    loop = ProbingLoop(GridPlanner(grid), SHAPE, np.random.default_rng(0), iterations=3, per_iteration=8,
                       budget=len(grid))
    sent = []
    while (t := loop.next_targets(prediction())) is not None:
        sent.append(t)
        loop.record(touch_all(t, du=0.3))
    np.testing.assert_array_equal(np.concatenate(sent), grid)
    assert [len(t) for t in sent] == [8, 8, len(grid) - 16] and loop.stop_reason == "budget"


def test_live_loop_lays_the_exhaustive_grid_over_the_reachable_pixels_or_the_image():
    cam = PinholeCamera(16, 12, 12.0, 12.0, 7.5, 5.5)
    loop, notes = live_loop(LiveLoopSettings(exhaustive_points=30, exhaustive_batch=7), prediction(), cam,
                            np.random.default_rng(0))
    assert 25 <= loop.budget <= 35 and loop.per_iteration == 7 and "grid points" in notes[-1]
    loop, _ = live_loop(LiveLoopSettings(strategy="greedy_variance", iterations=2, per_iteration=3), prediction(),
                        cam, np.random.default_rng(0))
    assert loop.budget == 6 and loop.planner.name == "greedy_variance"


def test_contacts_on_grid_projects_points_inside_the_image():
    cam = PinholeCamera(16, 12, 12.0, 12.0, 7.5, 5.5)
    pts = np.array([[0.0, 0.0, 0.05], [1.0, 0.0, 0.05]])      # the second projects far outside
    np.testing.assert_allclose(contacts_on_grid(pts, cam), [[7.5, 5.5, 0.05]])
    absurd = np.array([[0.0, 0.0, 1e30], [0.0, 0.0, 2.0]])      # a broken driver's points (issue 13): dropped
    assert contacts_on_grid(absurd, cam).shape == (0, 3)


def test_pending_predictions_complete_when_every_part_arrived_in_any_order():
    pending = PendingPredictions()
    status = ServerStatus(image_stamp_ns=7, measurements=0, measurements_stamp_ns=0, u_total=1e-6, predict_ms=1.0,
                          computed=True)
    pending.add_image(7, "variance", np.ones(SHAPE))
    pending.add_status(status)
    assert pending.complete(7) is None
    pending.add_image(7, "depth", np.full(SHAPE, 0.05))
    pending.add_image(7, "gradient", np.zeros(SHAPE))
    pred, st = pending.complete(7)
    assert st is status and pred.u_total == 1e-6 and pending.latest() == 7
    pending.add_image(3, "depth", np.zeros(SHAPE))
    pending.forget(7, older_too=True)
    assert pending.latest() is None and pending.images == {}
