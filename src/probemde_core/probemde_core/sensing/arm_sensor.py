"""`probemde benchmark --probe arm`: the simulated arms as the benchmark's touch sensor.

Planners choose among pixels an arm can reach in the *predicted* depth of each iteration, as a real
system must (``mask_from='ground_truth'``: in the true depth, the earlier, optimistic setting); with both
arms (the default) that is the union of what each reaches, and each target goes to an arm that reaches it.
Every strategy gets fresh simulated arms (their own model errors and tube state), seeded by (generator seed,
scene seed, strategy), and take each target and give each contact at the float32 of the ROS topics, so a
benchmark row is the live session of its scene to the last bit (touch.ArmTouch, ``rays_as_sent``). Failed
probes (unreachable, no contact, safety stop) give NaN rows and count against the strategy's attempts, not its
contacts. ``order`` is how each batch is visited (arm.ordering);
``approach`` where each probe's slow trace starts (probe.APPROACHES), from the iteration's predicted depth;
``transit`` how the tubes get from one probe to the next (probe.TRANSITS).
``margin_std`` > 0 keeps the predicted mask to pixels also reached in the depth that many predicted standard
deviations shallower (workspace.predicted_reachability_mask). ``stop_depths``: a safety stop gives the depth
the tip stopped at, on its pixel, as a touch (the surface lies at least that deep; an experiment, off by default).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ProbeMDEError
from ..planning.base import AllowedMask
from ..sim.scene import render_frame
from ..sim.scene import DEFAULT_SCENE_KIND, Scene, make_scene
from ..streams import run_generator
from .touch_sensor import Toucher, valid_depth
from ..arm.ordering import check_order
from ..arm.probe import check_approach, check_transit
from ..arm.touch import ArmTouch
from ..arm.workspace import ArmConfigs, as_configs, predicted_reachability_mask, reachability_mask


class ArmWorld:
    """World (see probemde_core.sensing.touch_sensor) whose touches are probes of the simulated concentric-tube arms.

    ``cfg``: one ArmConfig, a sequence of them, or None for every arm of the system (right and left).
    """

    name = "arm_touch"

    def __init__(self, cfg: ArmConfigs | None = None, seed: int = 0, mask_from: str = "predicted",
                 order: str = "travel", approach: str = "standoff", margin_std: float = 0.0,
                 stop_depths: bool = False, transit: str = "direct", scene_kind: str = DEFAULT_SCENE_KIND):
        if not margin_std >= 0.0:
            raise ProbeMDEError(f"margin_std must be >= 0, got {margin_std}")
        if mask_from not in ("predicted", "ground_truth"):
            raise ProbeMDEError(f"mask_from must be 'predicted' or 'ground_truth', got '{mask_from}'")
        self.order, self.approach, self.transit = check_order(order), check_approach(approach), check_transit(transit)
        self.cfgs = as_configs(cfg)
        self.seed = int(seed)
        self.mask_from = mask_from
        self.margin_std = float(margin_std)
        self.stop_depths = bool(stop_depths)
        self.scene_kind = scene_kind
        self._scenes: dict[int, tuple[Any, Scene]] = {}     # id(frame) -> (frame, scene), one at a time

    def render(self, seed: int, width: int, height: int) -> Any:
        scene = make_scene(int(seed), kind=self.scene_kind)
        frame = render_frame(scene, int(width), int(height))
        self._scenes = {id(frame): (frame, scene)}
        return frame

    def allowed(self, frame: Any) -> AllowedMask:
        """Pixels whose ray an arm can trace to the surface: per prediction, from its depth (default), or
        valid pixels reachable in the scene's true depth."""
        if self.mask_from == "predicted":
            return lambda prediction: predicted_reachability_mask(frame.camera, prediction.depth, prediction.variance,
                                                                  self.cfgs, self.margin_std)
        return valid_depth(frame) & reachability_mask(frame.camera, np.asarray(frame.depth, dtype=np.float64),
                                                      self.cfgs)

    def toucher(self, frame: Any, strategy: str) -> Toucher:
        scene = self._scenes[id(frame)][1]
        rng = run_generator(self.seed, scene.seed, strategy)
        return ArmTouch(scene, frame.camera, self.cfgs, rng, order=self.order, approach=self.approach,
                        stop_depths=self.stop_depths, transit=self.transit, rays_as_sent=True)
