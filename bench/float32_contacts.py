"""Does the float32 of the contacts' point cloud explain where a live session parts from its benchmark row? One
scene's arm benchmark row as the benchmark runs it, and again with every contact rounded to float32 on its way
back, as /probemde/measurements carries it; compare both with `probemde session --seed S --strategy S`.

    python -m bench.float32_contacts --seed 200000 --strategy probemde
"""
from __future__ import annotations

import argparse

import numpy as np

from probemde_core import benchmark as bm
from probemde_core.arm.config import arm_selection, load_arm_configs
from probemde_core.arm.world import ArmWorld
from probemde_core.ensemble import Ensemble, arm_touch_weights
from probemde_core.planners import with_arm_touch_options


class Float32Contacts(ArmWorld):
    """The benchmark's arms, whose contacts (u, v, depth_m) come back rounded to float32."""

    def toucher(self, frame, strategy):
        touch = super().toucher(frame, strategy)

        class Rounded:
            def __getattr__(self, name):
                return getattr(touch, name)

            def __call__(self, pixels):
                return np.asarray(touch(pixels), dtype=np.float32).astype(np.float64)

        return Rounded()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--strategy", default="probemde")
    args = ap.parse_args()
    ensemble = Ensemble.load(arm_touch_weights())
    options = with_arm_touch_options({}, [args.strategy]).get(args.strategy, {})
    print(f"scene {args.seed}, {args.strategy}, both arms: AbsRel after each iteration, contacts")
    for world_type in (ArmWorld, Float32Contacts):
        world = world_type(load_arm_configs(arm_selection("both")), seed=0)
        scene = bm.run_scene(ensemble, args.seed, {args.strategy: bm.make_planner(args.strategy, **options)}, 5, 5,
                             world=world)
        run = scene.runs[args.strategy]
        curve = " ".join(f"{m['abs_rel']:.4f}" for m in run.metrics)
        print(f"{world_type.__name__:>16}: {curve}, {len(run.sparse_points)} contacts")
    print(f"reproduce: python -m bench.float32_contacts --seed {args.seed} --strategy {args.strategy}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
