"""Cost-aware probe order: the batch is visited so that the arm moves least between probes."""
import itertools

import numpy as np
import pytest

from probemde_core.arm.arm_config import load_arm_config
from probemde_core.arm.ordering import EXACT_TOUR_UP_TO, cheapest_tour, rotation_seconds, transit_seconds, \
    travel_order


@pytest.fixture(scope="module")
def cfg():
    return load_arm_config()


def _tour_cost(first, between, order):
    return first[order[0]] + sum(between[a, b] for a, b in zip(order[:-1], order[1:]))


def test_rotation_time_wraps_angles_and_uses_the_rotation_speed(cfg):
    v = cfg.speeds.rotation_rad_s
    assert rotation_seconds(np.array([0.1, 0.0]), np.array([0.3, -0.2]), cfg) == pytest.approx(0.4 / v)
    # 3.0 rad to -3.0 rad is 0.28 rad the short way round
    assert rotation_seconds(np.array([3.0, 0.0]), np.array([-3.0, 0.0]), cfg) == pytest.approx((2 * np.pi - 6) / v)


def test_a_direct_move_takes_its_slowest_joint_or_the_tips_straight_distance(cfg):
    s = cfg.speeds
    a, tip = np.array([0.0, 0.01, 0.0, 0.005]), np.zeros(3)
    turn = np.array([0.5, 0.01, -0.2, 0.005])                           # rotations only, the tip 1 mm away
    assert transit_seconds(a, turn, tip, np.array([0.001, 0, 0]), cfg) == pytest.approx(0.5 / s.rotation_rad_s)
    far = np.array([0.0, 0.012, 0.0, 0.005])                            # 2 mm of extension, the tip 20 mm away
    assert transit_seconds(a, far, tip, np.array([0, 0, 0.02]), cfg) == pytest.approx(0.02 / s.approach_speed_m_s)
    wrapped = np.array([2 * np.pi - 0.1, 0.01, 0.0, 0.005])            # the short way round
    assert transit_seconds(a, wrapped, tip, tip, cfg) == pytest.approx(0.1 / s.rotation_rad_s)


def test_the_cheapest_tour_is_the_best_of_every_order_and_a_permutation_beyond(cfg):
    rng = np.random.default_rng(4)
    for n in range(1, EXACT_TOUR_UP_TO + 1):
        first, between = rng.uniform(0, 5, n), rng.uniform(0, 5, (n, n))
        tour = cheapest_tour(first, between)
        best = min(_tour_cost(first, between, p) for p in itertools.permutations(range(n)))
        assert sorted(tour.tolist()) == list(range(n))
        assert _tour_cost(first, between, tour) == pytest.approx(best)
    n = EXACT_TOUR_UP_TO + 2
    tour = cheapest_tour(rng.uniform(0, 5, n), rng.uniform(0, 5, (n, n)))
    assert sorted(tour.tolist()) == list(range(n))


def test_travel_order_through_the_channel_turns_the_tubes_least_with_unreachable_targets_last(cfg):
    rng = np.random.default_rng(3)
    seeds = np.zeros((6, 3, 4))
    seeds[..., [0, 2]] = rng.uniform(-np.pi, np.pi, (6, 3, 2))
    points = rng.uniform(-0.01, 0.01, (6, 3))
    seeds[2], points[2] = np.nan, np.nan                                # a ray the arm cannot reach
    order = travel_order(np.zeros(4), np.zeros(3), points, seeds, cfg, "channel")
    assert sorted(order.tolist()) == list(range(6)) and order[-1] == 2
    reachable = [i for i in range(6) if i != 2]

    def turned(tour):                                                   # each move: its cheapest pair of seeds
        at, total = [np.zeros(2)], 0.0
        for i in tour:
            total += min(rotation_seconds(a, b, cfg) for a in at for b in seeds[i][:, [0, 2]])
            at = list(seeds[i][:, [0, 2]])
        return total

    assert turned(order[:-1]) == pytest.approx(min(turned(p) for p in itertools.permutations(reachable)))


def test_targets_on_a_circle_are_visited_around_it(cfg):
    angles = np.array([0.0, 2.0, 0.5, 1.5, 1.0])
    seeds = np.zeros((5, 1, 4))
    seeds[:, 0, 0] = angles
    order = travel_order(np.array([-0.1, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros((5, 3)), seeds, cfg, "channel")
    np.testing.assert_array_equal(order, [0, 2, 4, 3, 1])


def test_a_parked_arm_visits_starts_along_a_line_in_order_and_a_retracted_one_turns_least_first(cfg):
    x = np.array([0.0, 0.004, 0.001, 0.003, 0.002])                    # starts 1 mm apart along x, shuffled
    points = np.stack([x, np.zeros(5), np.full(5, 0.02)], axis=1)
    seeds = np.zeros((5, 1, 4))
    seeds[:, 0, 1] = 0.01                                               # the same extensions: the tip decides
    seeds[:, 0, 0] = 1.0 - 50 * x                                       # rotations that decide from the channel
    parked = np.array([0.0, 0.01, 0.0, 0.0])
    order = travel_order(parked, np.array([-0.001, 0.0, 0.02]), points, seeds, cfg, "direct")
    np.testing.assert_array_equal(order, [0, 2, 4, 3, 1])
    retracted = np.array([1.0 - 50 * 0.005, 0.0, 0.0, 0.0])            # nearest in rotation to the start at x = 4
    np.testing.assert_array_equal(travel_order(retracted, np.zeros(3), points, seeds, cfg, "direct"), [1, 3, 4, 2, 0])
