"""Concentric-tube arm kinematics: URDF, actuator -> joint mapping, FK, Jacobian, IK, workspace, config; the
left arm as the right arm's mirror image, and config files that extend another."""
import math
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

from probemde_core.arm import arcs
from probemde_core.arm.arm_config import (DEFAULT_ARMS, arm_config_from_dict, load_arm_config, load_arm_configs,
                                      to_dict)
from probemde_core.arm.kinematics import actuators_to_joints, arm_kinematics
from probemde_core.arm.urdf import generate_urdf, joint_names, main as urdf_main, system_urdf, urdf_path
from probemde_core.arm.workspace import arm_workspace, wrap_angle
from probemde_core.config import config_dir
from probemde_core.errors import ProbeMDEError


@pytest.fixture(scope="module")
def cfg():
    return load_arm_config()


@pytest.fixture(scope="module")
def kin(cfg):
    return arm_kinematics(cfg)


def random_actuators(kin, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(kin.lower.numpy(), kin.upper.numpy(), size=(n, 4))


@pytest.mark.parametrize("name", DEFAULT_ARMS)
def test_committed_urdf_is_generated_from_config(name):
    arm = load_arm_config(name)
    assert urdf_path(arm).read_text() == generate_urdf(arm), \
        f"urdf/{arm.urdf} is stale: run python -m probemde_core.arm"


def test_urdf_check_command_covers_every_arm(capsys):
    assert urdf_main(["--check"]) == 0
    out = capsys.readouterr().out
    assert all(f"{load_arm_config(n).urdf} is up to date" in out for n in DEFAULT_ARMS)


def test_system_urdf_holds_every_arm_once_and_the_endoscope_once():
    """/robot_description's URDF: each arm's joints exactly once, the shared camera frames once, and the merged
    tree gives each arm the same tip as its own URDF."""
    arms = load_arm_configs()
    text = system_urdf(arms)
    root = ET.fromstring(text)
    names = [e.get("name") for e in root if e.tag in ("link", "joint")]
    assert len(names) == len(set(names))
    movable = [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]
    assert sorted(movable) == sorted(n for a in arms for n in joint_names(a))
    for arm in arms:
        tip = arm.link_prefix + "probe_tip"
        merged = pk.build_serial_chain_from_urdf(text.encode(), end_link_name=tip, root_link_name="camera_optical")
        own = pk.build_serial_chain_from_urdf(urdf_path(arm).read_bytes(), end_link_name=tip,
                                              root_link_name="camera_optical")
        q = actuators_to_joints(torch.tensor([[0.3, 0.01, -0.2, 0.008]], dtype=torch.float64), arm)
        a = merged.to(dtype=torch.float64).forward_kinematics(q).get_matrix()
        b = own.to(dtype=torch.float64).forward_kinematics(q).get_matrix()
        assert torch.allclose(a, b)
    with pytest.raises(ProbeMDEError, match="at least one arm"):
        system_urdf([])


def _urdf_names(arm):
    root = ET.fromstring(urdf_path(arm).read_text())
    return [e.get("name") for e in root if e.tag in ("link", "joint")]


def test_left_urdf_prefixes_every_arm_link_and_joint_and_shares_the_camera():
    right, left = load_arm_configs()
    assert (right.name, right.link_prefix, left.name, left.link_prefix) == ("right", "", "left", "left_")
    shared = {"endoscope_tip", "camera_optical", "camera_optical_joint"}
    r, l = _urdf_names(right), _urdf_names(left)
    assert shared <= set(r) and shared <= set(l)
    assert [n if n in shared else "left_" + n for n in r] == l
    assert {"arm_base", "probe_tip"} <= set(r) and {"left_arm_base", "left_probe_tip"} <= set(l)
    assert joint_names(left) == ["left_" + n for n in joint_names(right)]
    assert arm_kinematics(left).backbone_names[:2] == ["left_arm_base", "left_channel_exit"]


def test_left_arm_is_the_mirror_image_of_the_right():
    """Mirroring across the camera's y-z plane (x -> -x) maps each tube rotation theta to pi - theta."""
    right, left = load_arm_configs()
    kr, kl = arm_kinematics(right), arm_kinematics(left)
    a = random_actuators(kr, 200, seed=7)
    mirrored = a.copy()
    mirrored[:, [0, 2]] = wrap_angle(np.pi - a[:, [0, 2]])
    assert kl.within_limits(mirrored).all()
    tip_r, tip_l = kr.forward(a).numpy(), kl.forward(mirrored).numpy()
    np.testing.assert_allclose(tip_l, tip_r * [-1.0, 1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(tip_l, arcs.tip_position(left, mirrored), atol=1e-8)
    # the same actuator values do not mirror (the map matters), and the two arms sit 7 mm apart
    assert np.abs(kl.forward(a).numpy() - tip_r * [-1.0, 1.0, 1.0]).max() > 0.005
    base_l = kl.frames(np.zeros((1, 4)))[kl.chain.frame_to_idx["left_arm_base"], 0, :3, 3].numpy()
    np.testing.assert_allclose(base_l, [-0.0035, 0.0005, 0.0], atol=1e-12)
    # the channel tilts away from the optical axis on each side
    assert arcs.base_transform(right)[0, 2] > 0 > arcs.base_transform(left)[0, 2]


def test_left_config_is_the_right_one_with_only_the_mirrored_values_changed():
    right, left = load_arm_configs()
    d = to_dict(right)
    d.update(name="left", link_prefix="left_", urdf="virtuoso_arm_left.urdf")
    d["endoscope"] = {"arm_base_xyz_m": [-0.0035, 0.0005, 0.0], "clearance_tilt_deg": -5.0}
    assert to_dict(left) == d


@pytest.fixture
def config_copy(tmp_path):
    shutil.copy(config_dir() / "arm.yaml", tmp_path / "arm.yaml")
    return tmp_path


def _write(folder, name, text):
    (folder / name).write_text(text)


def test_extends_applies_dotted_overrides_through_a_chain(config_copy):
    _write(config_copy, "b.yaml", "extends: arm.yaml\noverrides:\n  name: b\n  link_prefix: b_\n  urdf: b.urdf\n"
                                  "  outer.curvature_per_m: 35.0\n  sensor: {noise_std_pf: 0.02}\n")
    _write(config_copy, "c.yaml", "extends: b.yaml\noverrides:\n  tubes.inner.segments: 4\n  name: c\n")
    c = load_arm_config("c.yaml", config_copy)
    assert (c.name, c.link_prefix, c.urdf, c.outer.curvature_per_m, c.inner.segments, c.sensor.noise_std_pf) == \
        ("c", "b_", "b.urdf", 35.0, 4, 0.02)
    assert c.probing == load_arm_config().probing                     # the rest comes from arm.yaml


@pytest.mark.parametrize("files, match", [
    ({"x.yaml": "extends: nowhere.yaml\n"}, "extends 'nowhere.yaml', which does not exist"),
    ({"x.yaml": "extends: y.yaml\n", "y.yaml": "extends: x.yaml\n"}, "cycle x.yaml -> y.yaml -> x.yaml"),
    ({"x.yaml": "extends: arm.yaml\noverrides:\n  sensor.bogus_pf: 1\n"}, "override 'sensor.bogus_pf' names no key"),
    ({"x.yaml": "extends: arm.yaml\noverrides:\n  bogus.x: 1\n"}, "'bogus' does not exist"),
    ({"x.yaml": "extends: arm.yaml\nname: x\n"}, "holds only 'extends' and 'overrides'; unknown key"),
    ({"x.yaml": "extends: arm.yaml\noverrides: [1, 2]\n"}, "'overrides' must be a mapping"),
    ({"x.yaml": "extends: arm.yaml\noverrides:\n  sensor: 3\n"}, "replaces a section"),
    ({"x.yaml": "extends: arm.yaml\noverrides:\n  outer.segments: many\n"}, "tubes.outer.segments' has the wrong"),
    ({"x.yaml": "extends: arm.yaml\noverrides:\n  link_prefix: 'left'\n"}, "link_prefix must be"),
])
def test_extends_errors_name_the_problem(config_copy, files, match):
    for name, text in files.items():
        _write(config_copy, name, text)
    with pytest.raises(ProbeMDEError, match=match.replace("(", r"\(").replace("[", r"\[")):
        load_arm_config("x.yaml", config_copy)


def test_arms_of_one_system_need_their_own_names(config_copy):
    _write(config_copy, "twin.yaml", "extends: arm.yaml\noverrides:\n  urdf: twin.urdf\n  link_prefix: twin_\n")
    with pytest.raises(ProbeMDEError, match="share the name 'right'"):
        load_arm_configs(["arm.yaml", "twin.yaml"], config_copy)
    with pytest.raises(ProbeMDEError, match="at least one"):
        load_arm_configs([])


def test_urdf_loads_in_pytorch_kinematics(cfg):
    chain = pk.build_chain_from_urdf(urdf_path(cfg).read_bytes())
    frames = chain.get_frame_names(exclude_fixed=False)
    for name in ("endoscope_tip", "camera_optical", "arm_base", "channel_exit", "outer_tip", "inner_tip", "probe_tip"):
        assert name in frames
    assert chain.get_joint_parameter_names() == joint_names(cfg)
    # camera_optical follows REP 103 relative to the body frame: optical z = body x (forward)
    T = chain.forward_kinematics(torch.zeros(1, chain.n_joints))["camera_optical"].get_matrix()[0]
    assert torch.allclose(T[:3, 2], torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)


def test_arm_base_is_a_few_mm_from_the_camera(cfg, kin):
    T = kin.frames(np.zeros((1, 4)))[kin.chain.frame_to_idx["arm_base"], 0]
    offset = T[:3, 3].numpy()
    assert np.allclose(offset, cfg.endoscope.arm_base_xyz_m, atol=1e-9)
    assert 0.001 < np.linalg.norm(offset) < 0.01


def test_fk_matches_closed_form_constant_curvature_arc(cfg, kin):
    """Outer tube alone, bending in the plane turned by phi: tip on the analytic circle."""
    kappa, lc = cfg.outer.curvature_per_m, cfg.outer.curved_length_m
    tilt = math.radians(cfg.endoscope.clearance_tilt_deg)
    R_tilt = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    w = cfg.probe_wire.length_m
    for phi, s in [(0.0, 0.01), (0.7, lc), (-2.5, 0.004), (3.0, 0.025)]:
        a = kappa * s
        # arc end in the bending plane, then the straight wire along the end tangent
        local = np.array([(1 - math.cos(a)) / kappa + w * math.sin(a), 0.0, math.sin(a) / kappa + w * math.cos(a)])
        Rz = np.array([[math.cos(phi), -math.sin(phi), 0], [math.sin(phi), math.cos(phi), 0], [0, 0, 1]])
        expected = np.asarray(cfg.endoscope.arm_base_xyz_m) + R_tilt @ Rz @ local
        got = kin.forward(np.array([[phi, s, 0.0, 0.0]])).numpy()[0]
        assert np.allclose(got, expected, atol=1e-8), (phi, s, got - expected)


def test_fk_matches_closed_form_two_tubes(cfg, kin):
    a = random_actuators(kin, 300)
    a[:50, 1] = cfg.outer.curved_length_m + 0.003      # straight part of the outer tube exposed
    assert np.abs(kin.forward(a).numpy() - arcs.tip_position(cfg, a)).max() < 1e-8
    scale = (1.02, 0.97)                                # the perturbed "real" arm too
    assert np.abs(kin.forward(a, scale).numpy() - arcs.tip_position(cfg, a, scale)).max() < 1e-8


def test_joint_mapping_explicit_values(cfg):
    n = cfg.outer.segments
    lc, kappa = cfg.outer.curved_length_m, cfg.outer.curvature_per_m
    a = torch.tensor([[0.3, lc + 0.002, -0.5, 0.01]], dtype=torch.float64)
    q = actuators_to_joints(a, cfg)[0].numpy()
    names = joint_names(cfg)
    j = {name: q[i] for i, name in enumerate(names)}
    assert j["outer_rotation"] == pytest.approx(0.3)
    assert j["inner_rotation"] == pytest.approx(-0.8)          # relative to the outer tube
    assert j["outer_translation"] == pytest.approx(0.002)      # straight part beyond the curved length
    bends = sum(v for k, v in j.items() if k.startswith("outer_bend"))
    assert bends == pytest.approx(kappa * lc)
    assert j["outer_chord_1"] == pytest.approx(2 * math.sin(kappa * lc / (2 * n)) / kappa)
    assert j["outer_bend_0"] == pytest.approx(kappa * lc / (2 * n))
    assert j[f"outer_bend_{n}"] == pytest.approx(kappa * lc / (2 * n))
    assert j["outer_bend_1"] == pytest.approx(kappa * lc / n)
    ki = cfg.inner.curvature_per_m
    assert j["inner_translation"] == 0.0                        # inner extension inside its curved length
    assert sum(v for k, v in j.items() if k.startswith("inner_bend")) == pytest.approx(ki * 0.01)
    assert len(q) == len(names) == 2 * (3 + 2 * n)


def test_joint_mapping_derivative_matches_finite_differences(cfg, kin):
    a = torch.as_tensor(random_actuators(kin, 20, seed=1))
    a[:, 1] = torch.clamp(a[:, 1], max=cfg.outer.curved_length_m - 0.002)   # away from the kink
    _, M = actuators_to_joints(a, cfg, with_derivative=True)
    h = 1e-7
    for k in range(4):
        d = torch.zeros(4, dtype=torch.float64)
        d[k] = h
        fd = (actuators_to_joints(a + d, cfg) - actuators_to_joints(a - d, cfg)) / (2 * h)
        assert torch.allclose(M[:, :, k], fd, atol=1e-6), k


def test_actuator_jacobian_matches_finite_differences(cfg, kin):
    a = random_actuators(kin, 25, seed=2)
    a[:, 1] = np.clip(a[:, 1], 0.001, cfg.outer.curved_length_m - 0.002)
    a[:, 3] = np.clip(a[:, 3], 0.001, cfg.inner.curved_length_m - 0.002)
    _, J = kin.tip_and_jacobian(a)
    steps = np.array([1e-6, 1e-8, 1e-6, 1e-8])
    for k in range(4):
        d = np.zeros(4)
        d[k] = steps[k]
        fd = (kin.forward(a + d) - kin.forward(a - d)) / (2 * steps[k])
        assert torch.allclose(J[:, :, k], fd, rtol=1e-5, atol=1e-7), k


def test_ik_converges_for_reachable_targets(cfg, kin):
    ws = arm_workspace(cfg)
    a = random_actuators(kin, 60, seed=3)
    targets = arcs.tip_position(cfg, a)
    sol = kin.solve(targets, ws.seed_candidates(targets, cfg.ik.seeds))
    assert sol.success.all()
    assert kin.within_limits(sol.actuators).all()
    err = np.linalg.norm(kin.forward(sol.actuators).numpy() - targets, axis=1)
    assert err.max() < cfg.ik.tolerance_m


def test_ik_reports_failure_for_unreachable_targets(cfg, kin):
    ws = arm_workspace(cfg)
    targets = np.array([[0.0, 0.0, 0.12],       # beyond the arm's length
                        [0.0, 0.0, -0.01],      # behind the camera
                        [-0.03, 0.0, 0.01]])    # far to the side, close in: the tubes cannot bend that much
    assert not ws.contains(targets).any()
    sol = kin.solve(targets, ws.seed_candidates(targets, cfg.ik.seeds))
    assert not sol.success.any()
    assert np.isnan(sol.actuators).all()
    assert (sol.error_m > cfg.ik.tolerance_m).all()


def test_workspace_holds_the_arms_tip_positions(cfg, kin):
    ws = arm_workspace(cfg)
    tips = arcs.tip_position(cfg, random_actuators(kin, 2000, seed=4))
    assert ws.contains(tips).mean() > 0.99
    reach = cfg.outer.extension_limits_m[1] + cfg.inner.extension_limits_m[1] + cfg.probe_wire.length_m
    far = np.asarray(cfg.endoscope.arm_base_xyz_m) + np.array([[0, 0, reach + 0.005], [reach, 0, 0.0]])
    assert not ws.contains(far).any()


def test_config_errors_name_the_problem(cfg):
    d = to_dict(cfg)
    d["safety"]["max_penetration_m"] = 0.0002
    with pytest.raises(ProbeMDEError, match="max_penetration_m"):
        arm_config_from_dict(d)
    d = to_dict(cfg)
    d["sensor"]["bogus"] = 1
    with pytest.raises(ProbeMDEError, match="unknown key"):
        arm_config_from_dict(d)
    d = to_dict(cfg)
    del d["tubes"]["inner"]
    with pytest.raises(ProbeMDEError, match="tubes"):
        arm_config_from_dict(d)
    d = to_dict(cfg)
    d["sensor"]["threshold_pf"] = 0.1          # noise + drift could fake a contact in free space
    with pytest.raises(ProbeMDEError, match="threshold_pf"):
        arm_config_from_dict(d)
    for bad in (-1e-4, 0.002):                 # a negative offset, or one that would move a touch behind the lens
        d = to_dict(cfg)
        d["sensor"]["depth_offset_m"] = bad
        with pytest.raises(ProbeMDEError, match="depth_offset_m"):
            arm_config_from_dict(d)
    d = to_dict(cfg)
    d["probing"]["park_backoff_m"] = 0.0       # a parked tip would rest where it first felt tissue
    with pytest.raises(ProbeMDEError, match="park_backoff_m"):
        arm_config_from_dict(d)
    assert arm_config_from_dict(to_dict(cfg)) == cfg


def test_urdf_joint_limits_hold_over_the_actuator_box(cfg, kin):
    lo, hi = (np.asarray(t) for t in kin.chain.get_joint_limits())
    corners = np.array(np.meshgrid(*zip(kin.lower.numpy(), kin.upper.numpy()), indexing="ij")).reshape(4, -1).T
    q = kin.joints(np.concatenate([corners, random_actuators(kin, 200, seed=5)])).numpy()
    assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all()


def test_a_copy_of_config_alone_still_finds_the_shipped_urdfs(tmp_path, monkeypatch):
    """PROBEMDE_CONFIG_DIR at a copy of config/ with no urdf/ beside it: the arms load and their URDFs come from
    the package's own urdf/; one the package lacks is refused with the folders searched."""
    from probemde_core.arm.kinematics import ArmKinematics

    copy = tmp_path / "lab" / "config"
    shutil.copytree(config_dir(), copy)
    monkeypatch.setenv("PROBEMDE_CONFIG_DIR", str(copy))
    config_dir.cache_clear()
    try:
        arms = load_arm_configs()
        assert [urdf_path(a).parent for a in arms] == [urdf_path(arms[0]).parent] * 2
        assert urdf_path(arms[0]).is_file() and not (tmp_path / "lab" / "urdf").exists()
        assert "left_probe_tip" in system_urdf(arms)
        ArmKinematics(arms[0])                           # not arm_kinematics: its cache holds the checkout's
        (copy / "arm.yaml").write_text((copy / "arm.yaml").read_text().replace("virtuoso_arm.urdf", "lab_arm.urdf"))
        lab = load_arm_config("arm.yaml")
        with pytest.raises(ProbeMDEError, match=r"'lab_arm.urdf' is in none of .*lab/urdf.*python -m probemde_core"):
            ArmKinematics(lab)
    finally:
        config_dir.cache_clear()
