"""Cost-aware probe order (beyond the paper, which defines a touch cost but does not use it): visit a batch's
targets so that the tubes turn as little as possible between probes.

With transit 'channel' every probe starts and ends retracted in the channel, so the extensions cost the same in any
order; what the order changes is how far the two tube rotations travel from one probe's stop to the next probe's
start (the arm keeps its rotations between probes). With transit 'direct' (probe.TRANSITS) the arm moves from a
parked pose, and the rotations (1 rad/s) still set most of a move's time next to a few millimetres of extension.
Each target's start rotations are estimated from the workspace table's seeds at the first reachable point of its
ray (no IK), and the batch is visited greedily, nearest rotation first.
"""
from __future__ import annotations

import numpy as np

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from .config import ArmConfig
from .workspace import Workspace, ray_samples_m, wrap_angle

#: How a batch of targets is probed: 'travel' (least tube rotation first, greedy) or 'given' (the planner's order).
ORDERS = ("travel", "given")
def check_order(order: str) -> str:
    """``order`` if it is one of ORDERS, else a ProbeMDEError naming the choices."""
    if order not in ORDERS:
        raise ProbeMDEError(f"probe order must be one of {', '.join(ORDERS)}, got '{order}'")
    return order


#: Workspace-table seeds per target whose rotations are candidates for its start.
START_CANDIDATES = 8


def rotation_seconds(a: np.ndarray, b: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Seconds to turn both tubes from rotations ``a`` (..., 2) to ``b`` (..., 2) at the rotation speed, wrapped."""
    d = np.abs(wrap_angle(np.asarray(b) - np.asarray(a)))
    return d.sum(-1) / cfg.speeds.rotation_rad_s


def start_rotations(ws: Workspace, camera: PinholeCamera, pixels: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """(n, START_CANDIDATES, 2) candidate (outer, inner) rotations at the start of each pixel's ray; NaN rows for a
    ray without a reachable point."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    out = np.full((len(px), START_CANDIDATES, 2), np.nan)
    if not len(px):
        return out
    t = ray_samples_m(cfg)
    rays = camera.rays(px)
    reach = ws.ray_reachable(rays, t)
    hit = reach.any(axis=1)
    if hit.any():
        first = np.argmax(reach[hit], axis=1)
        seeds = ws.seed_candidates(rays[hit] * t[first, None], START_CANDIDATES)          # (m, k, 4)
        out[hit] = seeds[..., [0, 2]]
    return out


def travel_order(current: np.ndarray, candidates: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Visiting order (a permutation of n) of targets with candidate start rotations (n, k, 2), from the arm's
    ``current`` (2,) rotations: nearest first, each target costing its cheapest candidate; unreachable targets last."""
    n = len(candidates)
    reachable = np.isfinite(candidates).all(axis=(1, 2))
    left = [i for i in range(n) if reachable[i]]
    order: list[int] = []
    at = np.asarray(current, dtype=np.float64)
    while left:
        cost = rotation_seconds(at[None, None], candidates[left], cfg)                     # (len(left), k)
        best = int(np.argmin(cost.min(axis=1)))
        i = left.pop(best)
        at = candidates[i, int(np.argmin(cost[best]))]
        order.append(i)
    return np.array(order + [i for i in range(n) if not reachable[i]], dtype=np.int64)
