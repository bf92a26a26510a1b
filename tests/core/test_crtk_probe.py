"""The CRTK driver's probe (arm/crtk_probe.py) driving the simulated CRTK device's core (arm/servo_arm.py) without
ROS: contacts where the simulated arm driver finds them, every safety limit and device fault ends the probe with its
outcome, and bad limits or hand-eye poses are refused with one clear line."""
import numpy as np
import pytest

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.crtk_probe import DEVICE_FAULT, HOLD, MOVE, SERVO, ProbeOutcome, RayProbe, Reading, \
    default_limits, ray_probe, sensed_contact
from probemde_core.arm.body import seen_tissue
from probemde_core.arm.probe import SimulatedArm, probe_target
from probemde_core.arm.servo_arm import Rigid, ServoArm, nominal_camera_from_base
from probemde_core.arm.workspace import reachability_mask
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.scene import render_frame

RES = 48
RATE_HZ = 200.0
#: a trace four times the config's speed (a shorter test)
STEP_M = 0.008 / RATE_HZ


@pytest.fixture(scope="module")
def world():
    scene = AirwayScene.from_seed(100003)
    frame = render_frame(scene, RES, RES)
    cfg = load_arm_configs(["arm.yaml"])[0]
    depth = frame.depth.astype(np.float64)
    v, u = np.nonzero(reachability_mask(frame.camera, depth, cfg))
    pick = np.random.default_rng(0).choice(len(u), size=3, replace=False)
    return scene, frame.camera, depth, cfg, np.stack([u[pick], v[pick]], 1).astype(np.float64)


def drive(device: ServoArm, probe: RayProbe | ProbeOutcome, *, silent_after_s: float = np.inf, fault: str = "",
          flag: bool = False, max_s: float = 60.0) -> tuple[ProbeOutcome, list[str]]:
    """The driver's loop at RATE_HZ against the device: its reading each period (none after ``silent_after_s``),
    the command sent back; the outcome and the commands' kinds."""
    kinds, now = [], 0.0
    reading = None
    while isinstance(probe, RayProbe) and probe.outcome is None and now < max_s:
        if now < silent_after_s:
            signal = device.capacitance_pf()
            if flag:
                signal = float(signal > probe.rule.sensor.baseline_pf + 1.0)
            reading = Reading(device.measured_tip_m(), signal, now, fault if now > 0.2 else "",
                              device.measured_actuators())
        command = probe.update(now, reading)
        if command is not None:
            kind, point = command
            kinds.append(kind)
            if kind == MOVE:
                device.move(point, probe.heading_base)
            elif kind == SERVO:
                device.servo(point)
            else:
                device.hold()
        device.tick()
        now += 1.0 / RATE_HZ
    return (probe.outcome if isinstance(probe, RayProbe) else probe), kinds


def start(world, pixel, **limits):
    scene, camera, depth, cfg, _ = world
    arm = SimulatedArm(cfg, np.random.default_rng(1))
    device = ServoArm(arm, scene, np.random.default_rng(2), overshoot_m=limits.pop("overshoot_m", 0.0))
    base = nominal_camera_from_base(arm)
    home = base.to_child(arm.nominal_tip(arm.home()))[0]
    lim = default_limits(cfg, RATE_HZ, transit="direct", step_m=STEP_M, max_speed_m_s=0.05, **limits)
    d = float(depth[int(pixel[1]), int(pixel[0])])
    body = (SimulatedArm(cfg, np.random.default_rng(0)), seen_tissue(camera, depth, [cfg], std_m=None))
    return device, ray_probe(camera, pixel, cfg, base, home, lim, 0.0, depth_m=d, body=body)


def test_a_contact_is_where_the_simulated_arm_driver_finds_it(world):
    """Over DDS with both arms: tests/ros/test_crtk_arm.py."""
    scene, camera, depth, cfg, pixels = world
    device, probe = start(world, pixels[0])
    outcome, kinds = drive(device, probe)
    assert outcome.status == "contact", outcome
    assert kinds[0] == MOVE and SERVO in kinds and HOLD not in kinds
    x, y, z, u, v = sensed_contact(outcome, camera, cfg)
    want = probe_target(scene, camera, pixels[0], SimulatedArm(cfg, np.random.default_rng(1)),
                        np.random.default_rng(3), seen_tissue(camera, depth, [cfg], std_m=None), "standoff", "direct")
    assert want.status == "contact"
    # the servo step, each one's encoder noise (~20 um at the tip) and the real arm's model error, which depends on
    # the pose each chose for the same tip (bench.crtk_contacts measures the spread)
    assert abs(z - want.depth_m) < STEP_M + 2e-4, (z, want.depth_m)
    assert np.hypot(u - want.measured_uv[0], v - want.measured_uv[1]) < 0.5


def test_a_contact_flag_works_as_the_capacitance(world):
    device, probe = start(world, world[4][0], contact_type="flag")
    outcome, _ = drive(device, probe, flag=True)
    assert outcome.status == "contact", outcome


def test_an_overshooting_device_is_a_safety_stop_and_the_probe_backs_off(world):
    device, probe = start(world, world[4][1], overshoot_m=0.0006)
    outcome, kinds = drive(device, probe)
    assert outcome.status == "safety_stop" and outcome.safety_stop == "tip", outcome
    assert "off its setpoint" in outcome.reason
    assert kinds[-1] == SERVO and HOLD not in kinds          # it backed off along the ray


@pytest.mark.parametrize("how,kw,reason", [
    ("silence", {"silent_after_s": 0.5}, "no measured_cp"),
    ("fault state", {"fault": "operating state FAULT"}, "reports a fault"),
])
def test_a_silent_or_faulted_device_is_held_at_once(world, how, kw, reason):
    device, probe = start(world, world[4][2])
    outcome, kinds = drive(device, probe, **kw)
    assert outcome.status == DEVICE_FAULT and reason in outcome.reason, outcome
    assert kinds[-1] == HOLD
    assert outcome.duration_s < 0.5 + 0.6 + 0.05, outcome      # within its watchdog of the silence


def test_a_probe_that_takes_too_long_is_a_device_fault(world):
    device, probe = start(world, world[4][0], timeout_s=0.3)
    outcome, kinds = drive(device, probe)
    assert outcome.status == DEVICE_FAULT and "longer than 0.3 s" in outcome.reason and kinds[-1] == HOLD


def test_a_ray_outside_the_workspace_is_unreachable_without_moving(world):
    _, camera, depth, cfg, _ = world
    arm = SimulatedArm(cfg, np.random.default_rng(1))
    base = nominal_camera_from_base(arm)
    sideways = np.array([-20.0 * RES, 0.0])              # a ray at ~87 degrees to the optical axis
    outcome = ray_probe(camera, sideways, cfg, base, np.zeros(3), default_limits(cfg, RATE_HZ), 0.0, body=None)
    assert isinstance(outcome, ProbeOutcome) and outcome.status == "unreachable"


def test_limits_and_hand_eye_poses_no_device_has_are_refused():
    cfg = load_arm_configs(["arm.yaml"])[0]
    with pytest.raises(ProbeMDEError, match="faster than max_speed_m_s"):
        default_limits(cfg, RATE_HZ, step_m=0.01)
    with pytest.raises(ProbeMDEError, match="contact_type 'touch'"):
        default_limits(cfg, RATE_HZ, contact_type="touch")
    with pytest.raises(ProbeMDEError, match="watchdog_s"):
        default_limits(cfg, RATE_HZ, watchdog_s=float("nan"))
    pose = Rigid.from_xyz_quat([0.01, 0.0, 0.002, 0.0, 0.0, np.sin(0.2), np.cos(0.2)])
    assert np.allclose(Rigid.from_xyz_quat(pose.xyz_quat()).rotation, pose.rotation)
    p = np.array([[0.001, 0.002, 0.003]])
    assert np.allclose(pose.to_child(pose.to_parent(p)), p)
    with pytest.raises(ValueError, match="7 finite numbers"):
        Rigid.from_xyz_quat([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a rotation"):
        Rigid.from_xyz_quat([0, 0, 0, 0, 0, 0, 0])


def test_the_tube_body_is_checked_against_the_map_as_the_simulated_arms_check_it(world):
    """A tissue map 40 % too near: the nominal body of the measured joints presses it and the probe stops on the body
    where the simulated arm driver stops too (the same check, arm/body.py, on every reading)."""
    scene, camera, depth, cfg, pixels = world
    near = depth * 0.6
    wrong = seen_tissue(camera, near, [cfg], std_m=None)
    for pixel in pixels[:1]:
        arm = SimulatedArm(cfg, np.random.default_rng(1))
        device = ServoArm(arm, scene, np.random.default_rng(2))
        base = nominal_camera_from_base(arm)
        lim = default_limits(cfg, RATE_HZ, transit="direct", step_m=STEP_M, max_speed_m_s=0.05)
        probe = ray_probe(camera, pixel, cfg, base, base.to_child(arm.nominal_tip(arm.home()))[0], lim, 0.0,
                          float(near[int(pixel[1]), int(pixel[0])]),
                          body=(SimulatedArm(cfg, np.random.default_rng(0)), wrong))
        outcome, _ = drive(device, probe)
        want = probe_target(scene, camera, pixel, SimulatedArm(cfg, np.random.default_rng(1)),
                            np.random.default_rng(3), wrong, "standoff", "direct")
        assert (outcome.status, outcome.safety_stop) == (want.status, want.safety_stop), (outcome, want.reason)
        assert outcome.safety_stop == "body" and "tube body presses" in outcome.reason, outcome
