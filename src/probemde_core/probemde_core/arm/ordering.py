"""Cost-aware probe order (beyond the paper, which defines a touch cost but does not use it): visit a batch's
targets in the order that moves the arm least between probes.

With transit 'channel' every probe starts and ends retracted in the channel, so the extensions cost the same in any
order; what the order changes is how far the two tube rotations travel from one probe's stop to the next probe's
start (the arm keeps its rotations between probes). With transit 'direct' (arm.policy.TRANSITS) the arm parks near each
probe's start and moves to the next start in one joint-space line: the move takes at least as long as its slowest
joint and as the tip's straight distance at approach speed (``transit_seconds``). Each target's start (the point of
its ray where the trace begins, and candidate actuators from the workspace table's seeds there; no IK) is estimated
by ``start_poses``, and the tour through a batch is the cheapest of all orders for up to EXACT_TOUR_UP_TO targets,
nearest first beyond.
"""
from __future__ import annotations

import itertools

import numpy as np

from ..camera import PinholeCamera
from .arm_config import ArmConfig
from .workspace import Workspace, joint_seconds, ray_samples_m, trace_start, wrap_angle


#: Workspace-table seeds per target whose actuators are candidates for its start.
START_CANDIDATES = 8
#: Tours through at most this many targets are searched exhaustively (7! = 5040 orders); longer ones greedily.
EXACT_TOUR_UP_TO = 7


def rotation_seconds(a: np.ndarray, b: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Seconds to turn both tubes from rotations ``a`` (..., 2) to ``b`` (..., 2) at the rotation speed, wrapped."""
    d = np.abs(wrap_angle(np.asarray(b) - np.asarray(a)))
    return d.sum(-1) / cfg.speeds.rotation_rad_s


def transit_seconds(a: np.ndarray, b: np.ndarray, tip_a_m: np.ndarray, tip_b_m: np.ndarray,
                    cfg: ArmConfig) -> np.ndarray:
    """Lower bound on the seconds of a joint-space line from actuators ``a`` to ``b`` (..., 4) whose tip goes from
    ``tip_a_m`` to ``tip_b_m`` (..., 3): its slowest joint, or the tip's straight distance at approach speed."""
    joints = joint_seconds(a, b, cfg).max(-1)
    tip = np.linalg.norm(np.asarray(tip_b_m) - np.asarray(tip_a_m), axis=-1) / cfg.speeds.approach_speed_m_s
    return np.maximum(joints, tip)


def start_poses(ws: Workspace, camera: PinholeCamera, pixels: np.ndarray, cfg: ArmConfig,
                start_ranges_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Where each pixel's probe starts: points (n, 3) on its ray, at the first reachable waypoint or (where
    ``start_ranges_m`` (n,) is finite, as with the standoff approach) the first at that range within the ray's
    first reachable run; and (n, START_CANDIDATES, 4) candidate actuators there. NaN for a ray it cannot reach."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = np.full((len(px), 3), np.nan)
    seeds = np.full((len(px), START_CANDIDATES, 4), np.nan)
    if not len(px):
        return points, seeds
    t = ray_samples_m(cfg)
    rays = camera.rays(px)
    first, last = ws.ray_runs(rays, t)
    hit = first >= 0
    if start_ranges_m is not None:
        first = np.where(hit, trace_start(first, last, t, np.asarray(start_ranges_m).reshape(-1)), first)
    if hit.any():
        points[hit] = rays[hit] * t[first[hit], None]
        seeds[hit] = ws.seed_candidates(points[hit], START_CANDIDATES)
    return points, seeds


def cheapest_tour(first_s: np.ndarray, between_s: np.ndarray) -> np.ndarray:
    """Order (a permutation of n) visiting every target once that minimises ``first_s`` (n,) of the first target
    plus ``between_s`` (n, n) [from, to] of each later move: every order up to EXACT_TOUR_UP_TO, else nearest first."""
    n = len(first_s)
    if n <= 1:
        return np.arange(n, dtype=np.int64)
    if n <= EXACT_TOUR_UP_TO:
        tours = np.array(list(itertools.permutations(range(n))), dtype=np.int64)
        cost = first_s[tours[:, 0]] + between_s[tours[:, :-1], tours[:, 1:]].sum(axis=1)
        return tours[int(np.argmin(cost))]
    order = [int(np.argmin(first_s))]
    left = [i for i in range(n) if i != order[0]]
    while left:
        order.append(left.pop(int(np.argmin(between_s[order[-1], left]))))
    return np.asarray(order, dtype=np.int64)


def travel_order(pose: np.ndarray, tip_m: np.ndarray, points_m: np.ndarray, seeds: np.ndarray, cfg: ArmConfig,
                 transit: str) -> np.ndarray:
    """Visiting order (a permutation of n) of targets starting at ``points_m`` (n, 3) with candidate actuators
    ``seeds`` (n, k, 4) (``start_poses``), for an arm at actuators ``pose`` (4,) with its tip at ``tip_m`` (3,): the
    cheapest tour in tube rotation (transit 'channel') or in ``transit_seconds`` from start to start (transit
    'direct': the arm parks near each start; from the retracted arm the first move goes through the channel).
    Each move costs its cheapest pair of candidates; unreachable targets come last."""
    n = len(points_m)
    reachable = np.nonzero(np.isfinite(seeds).all(axis=(1, 2)) & np.isfinite(points_m).all(axis=1))[0]
    s, p = seeds[reachable], points_m[reachable]
    pose = np.asarray(pose, dtype=np.float64)
    if transit == "direct":
        between = transit_seconds(s[:, None, :, None], s[None, :, None, :], p[:, None, None, None],
                                  p[None, :, None, None], cfg).min(axis=(2, 3))
        if max(pose[1], pose[3]) > 0.0:
            first = transit_seconds(pose, s, tip_m, p[:, None], cfg).min(axis=1)
        else:
            first = (rotation_seconds(pose[[0, 2]], s[..., [0, 2]], cfg)
                     + s[..., [1, 3]].max(-1) / cfg.speeds.translation_m_s).min(axis=1)
    else:
        rot = s[..., [0, 2]]
        between = rotation_seconds(rot[:, None, :, None], rot[None, :, None, :], cfg).min(axis=(2, 3))
        first = rotation_seconds(pose[[0, 2]], rot, cfg).min(axis=1)
    tour = reachable[cheapest_tour(first, between)]
    return np.concatenate([tour, np.setdiff1d(np.arange(n), reachable)]).astype(np.int64)
