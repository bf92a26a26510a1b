"""Cost-aware probe order: the batch is visited so that the tube rotations travel least."""
import itertools

import numpy as np
import pytest

from probemde_core.arm.config import load_arm_config
from probemde_core.arm.ordering import rotation_seconds, travel_order


@pytest.fixture(scope="module")
def cfg():
    return load_arm_config()


def _tour(current, cand, order, cfg):
    at, total = np.asarray(current, float), 0.0
    for i in order:
        cost = rotation_seconds(at[None], cand[i], cfg)
        total += cost.min()
        at = cand[i, int(np.argmin(cost))]
    return total


def test_rotation_time_wraps_angles_and_uses_the_rotation_speed(cfg):
    v = cfg.speeds.rotation_rad_s
    assert rotation_seconds(np.array([0.1, 0.0]), np.array([0.3, -0.2]), cfg) == pytest.approx(0.4 / v)
    # 3.0 rad to -3.0 rad is 0.28 rad the short way round
    assert rotation_seconds(np.array([3.0, 0.0]), np.array([-3.0, 0.0]), cfg) == pytest.approx((2 * np.pi - 6) / v)


def test_travel_order_is_a_permutation_with_unreachable_targets_last_and_beats_the_given_order(cfg):
    rng = np.random.default_rng(3)
    cand = rng.uniform(-np.pi, np.pi, (6, 3, 2))
    cand[2] = np.nan                                                  # a ray the arm cannot reach
    order = travel_order(np.zeros(2), cand, cfg)
    assert sorted(order.tolist()) == list(range(6)) and order[-1] == 2
    reachable = [i for i in range(6) if i != 2]
    travelled = _tour(np.zeros(2), cand, order[:-1], cfg)
    assert travelled <= _tour(np.zeros(2), cand, reachable, cfg)
    best = min(_tour(np.zeros(2), cand, p, cfg) for p in itertools.permutations(reachable))
    assert travelled <= 1.5 * best                                    # greedy, but close to the best tour here


def test_targets_on_a_circle_are_visited_around_it(cfg):
    angles = np.array([0.0, 2.0, 0.5, 1.5, 1.0])
    cand = np.stack([angles, np.zeros(5)], axis=1)[:, None, :]
    np.testing.assert_array_equal(travel_order(np.array([-0.1, 0.0]), cand, cfg), [0, 2, 4, 3, 1])
