"""How far the CRTK arm driver's contacts (arm/crtk_probe.py driving the simulated CRTK device's core,
arm/servo_arm.py, at the control rate, no ROS) lie from the simulated arm driver's (arm.probe.probe_target) on the
same targets: the same arms (model errors from one generator), the true depth as the tissue map (both check the tube
body against it), each target on the arm the drivers pick, the config's trace speed.

    python -m bench.crtk_contacts [--seeds 100000:100005] [--targets 8] [--resolution 64] [--rate 200]
        [--approach standoff]

Prints per scene and in total: targets, both drivers' outcomes, and for the targets both touched the depth
difference (median, 95th percentile, max) against the servo step; and the CRTK probe's simulated seconds.
"""
from __future__ import annotations

import argparse
import datetime
import platform

import numpy as np

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.body import seen_tissue
from probemde_core.arm.crtk_probe import APPROACHES, HOLD, MOVE, SERVO, RayProbe, Reading, default_limits, ray_probe, \
    sensed_contact
from probemde_core.arm.probe import SimulatedArm, probe_target
from probemde_core.arm.servo_arm import ServoArm, nominal_camera_from_base
from probemde_core.arm.touch import measured_contact
from probemde_core.arm.workspace import assign_arms, reachability_mask
from probemde_core.sim.scene import make_scene, render_frame


def run_crtk(device: ServoArm, probe, rate_hz: float):
    """The driver's loop against the device, one control period per step: (outcome, simulated seconds)."""
    now = 0.0
    while isinstance(probe, RayProbe) and probe.outcome is None:
        command = probe.update(now, Reading(device.measured_tip_m(), device.capacitance_pf(), now, "",
                                            device.measured_actuators()))
        if command is not None:
            kind, point = command
            if kind == MOVE:
                device.move(point, probe.heading_base)
            elif kind == SERVO:
                device.servo(point)
            elif kind == HOLD:
                device.hold()
        device.tick()
        now += 1.0 / rate_hz
    return (probe.outcome if isinstance(probe, RayProbe) else probe), now


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100000:100005", help="validation scenes A:B (default 100000:100005)")
    ap.add_argument("--targets", type=int, default=8, help="reachable targets per scene (default 8)")
    ap.add_argument("--resolution", type=int, default=64, help="image side (default 64)")
    ap.add_argument("--rate", type=float, default=200.0, help="the CRTK driver's control rate [Hz] (default 200)")
    ap.add_argument("--approach", choices=APPROACHES, default="standoff", help="the CRTK driver's approach "
                    "(default standoff)")
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.seeds.split(":"))
    cfgs = load_arm_configs()
    diffs, outcomes, seconds = [], [], []
    for seed in range(a, b):
        scene = make_scene(seed, 0)
        frame = render_frame(scene, args.resolution, args.resolution)
        camera, depth = frame.camera, frame.depth.astype(np.float64)
        v, u = np.nonzero(reachability_mask(camera, depth, cfgs))
        pick = np.random.default_rng(seed).choice(len(u), size=min(args.targets, len(u)), replace=False)
        pixels = np.stack([u[pick], v[pick]], 1).astype(np.float64)
        tissue = seen_tissue(camera, depth, cfgs, std_m=None)
        assigned = assign_arms(camera, pixels, cfgs, tissue=tissue)
        direct_rng, device_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        direct_arms = [SimulatedArm(c, direct_rng) for c in cfgs]
        device_arms = [SimulatedArm(c, device_rng) for c in cfgs]           # the same model errors
        devices = [ServoArm(arm, scene, device_rng) for arm in device_arms]
        here = []
        for px, k in zip(pixels, assigned):
            cfg, arm = cfgs[k], device_arms[k]
            base = nominal_camera_from_base(arm)
            home = base.to_child(arm.nominal_tip(arm.home()))[0]
            limits = default_limits(cfg, args.rate, transit="direct", approach=args.approach)
            probe = ray_probe(camera, px, cfg, base, home, limits, 0.0, float(depth[int(px[1]), int(px[0])]),
                              body=(SimulatedArm(cfg, np.random.default_rng(0)), tissue))     # the nominal model
            outcome, sim_s = run_crtk(devices[k], probe, args.rate)
            direct = probe_target(scene, camera, px, direct_arms[k], direct_rng, tissue, "standoff", "direct")
            outcomes.append((direct.status, outcome.status))
            seconds.append(sim_s)
            ours, theirs = sensed_contact(outcome, camera, cfg), measured_contact(direct, camera)
            if ours is not None and theirs is not None:
                here.append(abs(ours[2] - theirs[2]))
        diffs += here
        print(f"scene {seed}: {len(pixels)} targets, both touched {len(here)}, |depth difference| median "
              f"{np.median(here) * 1e3 if here else float('nan'):.3f} mm, max "
              f"{max(here) * 1e3 if here else float('nan'):.3f} mm", flush=True)
    d = np.asarray(diffs) * 1e3
    step_mm = cfgs[0].speeds.trace_speed_m_s / args.rate * 1e3
    agree = sum(x == y for x, y in outcomes)
    print(f"\n{len(outcomes)} targets on {b - a} validation scenes at {args.resolution}x{args.resolution}: outcomes "
          f"agree on {agree}; both touched {len(d)}; |depth difference| median {np.median(d):.3f} mm, 95th "
          f"percentile {np.percentile(d, 95):.3f} mm, max {d.max():.3f} mm (servo step {step_mm:.3f} mm); "
          f"within the servo step {np.mean(d <= step_mm) * 100:.0f} %, within 0.1 mm {np.mean(d <= 0.1) * 100:.0f} %")
    pairs = sorted({p for p in outcomes})
    print("outcomes (simulated driver -> CRTK): " + ", ".join(f"{x}->{y} {outcomes.count((x, y))}" for x, y in pairs))
    print(f"CRTK probe: median {np.median(seconds):.1f} s of device time per target")
    print(f"\nmachine: {platform.processor() or platform.machine()}, {datetime.date.today()}; reproduce: "
          f"python -m bench.crtk_contacts --seeds {args.seeds} --targets {args.targets} --resolution "
          f"{args.resolution} --rate {args.rate:g} --approach {args.approach}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
