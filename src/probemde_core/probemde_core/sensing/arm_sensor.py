"""`probemde benchmark --probe arm`: the simulated arms as the benchmark's touch sensor.

Planners choose among pixels an arm can reach in the *predicted* depth of each iteration, as a real
system must (``mask_from='ground_truth'``: in the true depth, the earlier, optimistic setting); with both
arms (the default) that is the union of what each reaches, and each target goes to an arm that reaches it.
Every strategy gets fresh simulated arms (their own model errors and tube state), seeded by (generator seed,
scene seed, strategy), and take each target and give each contact at the float32 of the ROS topics, so a
benchmark row is the live session of its scene to the last bit (touch.ArmTouch, ``rays_as_sent``). Failed
probes (unreachable, no contact, safety stop) give NaN rows and count against the strategy's attempts, not its
contacts. How the arms probe (batch order, approach, transit, the reach mask's margin, stop depths) is one
``arm.policy.ProbePolicy``.
"""
from __future__ import annotations

import numpy as np

from ..errors import ProbeMDEError
from ..planning.base import AllowedMask
from ..sim.scene import DEFAULT_SCENE_KIND, Frame
from ..streams import run_generator
from .touch_sensor import Toucher, TouchSensor, register_touch_sensor, valid_depth
from ..arm.policy import DEFAULT_POLICY, ProbePolicy
from ..arm.touch import ArmTouch
from ..arm.workspace import ArmConfigs, as_configs, predicted_reachability_mask, reachability_mask

@register_touch_sensor
class ArmSensor(TouchSensor):
    """Touches that are probes of the simulated concentric-tube arms (touch_sensor.TouchSensor).

    ``cfg``: one ArmConfig, a sequence of them, or None for every arm of the system (right and left).
    """

    probe, name = "arm", "arm_touch"
    sees_predictions = simulates_time = reports_results = True

    def __init__(self, cfg: ArmConfigs | None = None, *, seed: int = 0, scene_kind: str = DEFAULT_SCENE_KIND,
                 policy: ProbePolicy = DEFAULT_POLICY, mask_from: str = "predicted"):
        super().__init__(seed=seed, scene_kind=scene_kind)
        if mask_from not in ("predicted", "ground_truth"):
            raise ProbeMDEError(f"mask_from must be 'predicted' or 'ground_truth', got '{mask_from}'")
        if not isinstance(policy, ProbePolicy):
            raise ProbeMDEError(f"policy must be a ProbePolicy, got {type(policy).__name__}")
        self.policy = policy
        self.cfgs = as_configs(cfg)
        self.mask_from = mask_from

    def allowed(self, frame: Frame) -> AllowedMask:
        """Pixels whose ray an arm can trace to the surface: per prediction, from its depth (default), or
        valid pixels reachable in the scene's true depth."""
        if self.mask_from == "predicted":
            return lambda prediction: predicted_reachability_mask(frame.camera, prediction.depth, prediction.variance,
                                                                  self.cfgs, self.policy.reach_margin_std)
        return valid_depth(frame) & reachability_mask(frame.camera, np.asarray(frame.depth, dtype=np.float64),
                                                      self.cfgs)

    def toucher(self, frame: Frame, strategy: str) -> Toucher:
        scene = frame.scene
        rng = run_generator(self.seed, scene.seed, strategy)
        return ArmTouch(scene, frame.camera, self.cfgs, rng, policy=self.policy, rays_as_sent=True)
