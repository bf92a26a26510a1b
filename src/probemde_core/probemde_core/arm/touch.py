"""The simulated arms as a touch sensor (the ``sensing.touch_sensor.Toucher`` the benchmark's ``--probe arm`` mode and the
sessions use): each pixel sent to an arm that reaches it, batches visited in the order that moves the arms
least, one ``probe_target`` per pixel."""
from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from ..model.sparse import contacts_on_grid, targets_as_sent
from .body import NoBodyCheck, Tissue, seen_tissue
from .ordering import start_poses, travel_order
from .policy import DEFAULT_POLICY, ProbePolicy, check_order, check_transit
from .probe import ProbeResult, SimulatedArm, probe_target, standoff_range_m
from .workspace import ArmConfigs, as_configs, assign_arms


def batch_order(arms: Sequence[SimulatedArm], camera: PinholeCamera, pixels: np.ndarray, assigned: np.ndarray,
                tissue: Tissue | NoBodyCheck, approach: str, transit: str) -> np.ndarray:
    """Travel order (a permutation of n) of pixels (n, 2) sent to ``arms[assigned]``: arm by arm, each arm's
    targets in the order that moves it least from where it is (arm.ordering), their starts where ``probe_target``
    with this ``tissue``, ``approach`` and ``transit`` begins them."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    order: list[int] = []
    for k, arm in enumerate(arms):
        mine = np.nonzero(np.asarray(assigned) == k)[0]
        if len(mine) > 1:
            ranges = None
            if approach == "standoff":
                ranges = np.array([np.nan if (r := standoff_range_m(camera, p, tissue, arm.cfg)) is None else r
                                   for p in px[mine]])
            points, seeds = start_poses(arm.ws, camera, px[mine], arm.cfg, ranges)
            pose = arm.pose()
            mine = mine[travel_order(pose, arm.nominal_tip(pose)[0], points, seeds, arm.cfg, transit)]
        order.extend(mine.tolist())
    return np.asarray(order, dtype=np.int64)


def visiting_order(arms: Sequence[SimulatedArm], camera: PinholeCamera, pixels: np.ndarray, assigned: np.ndarray,
                   order: str, tissue: Tissue | NoBodyCheck, approach: str, transit: str) -> np.ndarray:
    """The order (a permutation of n) in which a batch of pixels (n, 2), sent to ``arms[assigned]``, is probed:
    ``batch_order`` for 'travel', as asked for 'given' (arm.policy.ORDERS)."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if check_order(order) == "given" or len(px) < 2:
        return np.arange(len(px))
    return batch_order(arms, camera, px, assigned, tissue, approach, check_transit(transit))


def iter_probe_batch(arms: Sequence[SimulatedArm], scene, camera: PinholeCamera, pixels: np.ndarray,
                     rng: np.random.Generator, tissue: Tissue | NoBodyCheck, policy: ProbePolicy = DEFAULT_POLICY
                     ) -> Iterator[tuple[int, int, ProbeResult | ProbeMDEError]]:
    """``probe_batch`` one probe per step, as ``policy`` says (its order, approach and transit): yields (i, arm_index, result), or the arm model's ProbeMDEError in place
    of the result, in the ``visiting_order``, with the same draws from ``rng``. A caller may stop between steps: the
    arms are then as after any probe (the live arm driver steps it from a timer, so it can cancel a batch)."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    assigned = assign_arms(camera, px, [a.cfg for a in arms], tissue=tissue)
    for i in visiting_order(arms, camera, px, assigned, policy.order, tissue, policy.approach, policy.transit):
        k = int(assigned[i])
        try:
            result: ProbeResult | ProbeMDEError = probe_target(scene, camera, px[i], arms[k], rng, tissue,
                                                               policy.approach, policy.transit)
        except ProbeMDEError as exc:
            result = exc
        yield int(i), k, result


def probe_batch(arms: Sequence[SimulatedArm], scene, camera: PinholeCamera, pixels: np.ndarray,
                rng: np.random.Generator, tissue: Tissue | NoBodyCheck, policy: ProbePolicy = DEFAULT_POLICY,
                on_result: Callable[[int, int, ProbeResult], None] | None = None,
                on_error: Callable[[int, ProbeMDEError], None] | None = None) -> list[ProbeResult | None]:
    """Probe a batch of pixels (n, 2), each with an arm that reaches its ray (workspace.assign_arms), in the
    ``visiting_order``: the one batch step of the benchmark's sensor (``ArmTouch``). ``tissue``: what the controllers
    check the tube bodies against (see probe). Results in the order asked. ``on_result(i, arm_index, result)`` as
    each probe ends; an arm-model error (ProbeMDEError) goes to ``on_error(i, error)`` and the batch goes on (None in
    its place), or is raised."""
    results: list[ProbeResult | None] = [None] * len(np.asarray(pixels).reshape(-1, 2))
    for i, k, result in iter_probe_batch(arms, scene, camera, pixels, rng, tissue, policy):
        if isinstance(result, ProbeMDEError):
            if on_error is None:
                raise result
            on_error(i, result)
            continue
        results[i] = result
        if on_result is not None:
            on_result(i, k, result)
    return results


def measured_contact(result: ProbeResult | None, camera: PinholeCamera) -> np.ndarray | None:
    """(u, v, depth_m) of a probe's contact as the MDE server and the planner read it from the float32
    /probemde/measurements cloud (``sparse.contacts_on_grid``); None without a contact in the image."""
    if result is None or result.status != "contact" or result.sensed_point_m is None:
        return None
    contact = contacts_on_grid(np.asarray(result.sensed_point_m, dtype=np.float32)[None], camera)
    return contact[0] if len(contact) else None


class ArmTouch:
    """The simulated arms as a touch sensor: ``touch(pixels (n, 2)) -> (n, 3)`` rows (u, v, depth_m), NaN rows
    on failure -- the ``sensing.touch_sensor.Toucher`` form the benchmark's ``--probe arm`` mode uses.

    Built from (scene, camera, arm config(s), rng): ``cfg`` is one ArmConfig, a sequence (one SimulatedArm each,
    with its own model errors and tube state, drawn from ``rng`` in order), or None for every arm of the system
    (config.DEFAULT_ARMS: right and left). Each pixel goes to an arm that reaches its ray
    (workspace.assign_arms). The arms probe one after another, never at once, so ``simulated_s`` is the sum of
    every probe's duration. A row holds the re-projected measured pixel and depth on contact, NaN on any failure
    (unreachable, no contact, safety stop, or a sensed point that re-projects outside the image); every
    ProbeResult is kept in ``results``, in the order probed, with the arm that probed it.
    ``policy`` (arm.policy.ProbePolicy): its ``order`` 'travel' probes a batch arm by arm, each arm's targets in the
    order that moves it least (arm.ordering); 'given' probes them as asked. Rows always come back in the order asked.
    Its ``approach`` (the standoff needs a depth map from ``see``) and ``transit``: see arm.policy. ``tissue`` is
    what the controllers check the tube bodies against (see ``probe``); ``see(depth_m, std_m)`` sets it to the
    surface of a (predicted) depth map before each batch, as the benchmark and the arm driver do; until then the
    sensor refuses to probe, unless built with ``tissue`` (a Tissue, or NO_BODY_CHECK on purpose).
    ``rays_as_sent``: take each pixel as an arm driver reads it from /probemde/probe_targets, its float32 ray (``sparse.targets_as_sent``), as the benchmark does to probe what the
    live session probes. A contact comes back as the MDE server and the planner read it from the float32
    /probemde/measurements cloud (``sparse.contacts_on_grid``).
    """

    def __init__(self, scene, camera: PinholeCamera, cfg: ArmConfigs | None = None,
                 rng: np.random.Generator | None = None, policy: ProbePolicy = DEFAULT_POLICY,
                 rays_as_sent: bool = False, tissue: Tissue | NoBodyCheck | None = None):
        self.scene, self.camera = scene, camera
        self.rays_as_sent = bool(rays_as_sent)
        if not isinstance(policy, ProbePolicy):
            raise ProbeMDEError(f"policy must be a ProbePolicy, got {type(policy).__name__}")
        self.policy = policy
        self.rng = rng if rng is not None else np.random.default_rng()
        self.cfgs = as_configs(cfg)
        self.arms = tuple(SimulatedArm(c, self.rng) for c in self.cfgs)
        self.results: list[ProbeResult] = []
        self.tissue: Tissue | NoBodyCheck | None = tissue

    def see(self, depth_m: np.ndarray, std_m: np.ndarray | None) -> None:
        """Check the tube bodies against the surface of this depth map (H, W) (m, e.g. the planner's prediction;
        any resolution of the camera's view) from now on; ``std_m`` (H, W, m) is its standard deviation (the
        ensemble's), None for an exact map (``body.seen_tissue``)."""
        d = np.asarray(depth_m, dtype=np.float64)
        self.tissue = seen_tissue(self.camera.scaled(d.shape[1], d.shape[0]), d, self.cfgs, std_m=std_m)

    def checked_tissue(self) -> Tissue | NoBodyCheck:
        """What the tube bodies are checked against; a ProbeMDEError before ``see`` (or a ``tissue`` given)."""
        if self.tissue is None:
            raise ProbeMDEError("the arms have no tissue to check their tube bodies against: see(depth_m, std_m) "
                                "first, or build the sensor with tissue=NO_BODY_CHECK where the check is skipped on "
                                "purpose")
        return self.tissue

    @property
    def arm(self) -> SimulatedArm:
        """The first arm (the only one when built from one config)."""
        return self.arms[0]

    @property
    def simulated_s(self) -> float:
        """Simulated seconds of probing so far (every probe's duration, failed ones included; arms in turn)."""
        return float(sum(r.duration_s for r in self.results))

    def assign(self, pixels: np.ndarray) -> np.ndarray:
        """Index into ``arms`` of the arm each pixel (n, 2) is sent to (workspace.assign_arms): after ``see``, one
        whose run covers the seen depth there with its body clear, where there is one."""
        return assign_arms(self.camera, np.asarray(pixels, dtype=np.float64).reshape(-1, 2), self.cfgs,
                           tissue=self.checked_tissue())

    def visiting_order(self, pixels: np.ndarray, assigned: np.ndarray | None = None) -> np.ndarray:
        """The order in which a batch of pixels (n, 2) is probed (a permutation of n)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        return visiting_order(self.arms, self.camera, px, self.assign(px) if assigned is None else assigned,
                              self.policy.order, self.checked_tissue(), self.policy.approach, self.policy.transit)

    def probe_pixel(self, pixel: Sequence[float], arm_index: int | None = None) -> ProbeResult:
        """Probe one pixel with arm ``arm_index`` (None: the assigned arm); the result is kept in ``results``."""
        k = int(self.assign(np.asarray(pixel, dtype=np.float64)[None])[0]) if arm_index is None else int(arm_index)
        res = probe_target(self.scene, self.camera, pixel, self.arms[k], self.rng, self.checked_tissue(),
                           self.policy.approach, self.policy.transit)
        self.results.append(res)
        return res

    def __call__(self, pixels: np.ndarray) -> np.ndarray:
        """Probe a batch of pixels (n, 2): (n, 3) contacts (u, v, depth_m), NaN rows where none was measured."""
        px = targets_as_sent(pixels, self.camera) if self.rays_as_sent else \
            np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        results = probe_batch(self.arms, self.scene, self.camera, px, self.rng, self.checked_tissue(), self.policy,
                              on_result=lambda i, k, res: self.results.append(res))
        out = np.full((len(px), 3), np.nan)
        for i, res in enumerate(results):
            contact = measured_contact(res, self.camera)
            if contact is not None:
                out[i] = contact
        return out
