"""Writes one URDF per arm (urdf/virtuoso_arm.urdf from config/arm.yaml, urdf/virtuoso_arm_left.urdf from
config/arm_left.yaml) and locates them.

Kinematic tree of one arm (all frames REP 103; camera_optical: z forward, x right, y down)::

    endoscope_tip -> camera_optical -> arm_base (working-channel exit) -> channel_exit (clearance tilt)
      -> outer_rotation (rev z) -> outer_translation (prism z: straight part) -> outer arc
      -> inner_rotation (rev z, relative to the outer tube) -> inner_translation -> inner arc -> probe_tip

Every link and joint from arm_base on carries the arm's ``link_prefix`` ('' for the right arm, 'left_' for the
left: left_arm_base ... left_probe_tip); endoscope_tip and camera_optical are the endoscope's, shared by the arms.

Each constant-curvature arc of angle a = kappa * s is ``segments`` sub-arcs written exactly as
bend(a/2N) chord(c) bend(a/N) chord(c) ... chord(c) bend(a/2N) with c = 2 sin(a/2N) / kappa, so every
node lies on the true arc. The joint values come from ``kinematics.actuators_to_joints`` (no <mimic>). Each node
of the backbone carries a sphere visual of the tube's radius, so URDF viewers (Foxglove, RViz) draw the tubes.

Run ``python -m probemde_core.arm`` after editing config/arm.yaml or config/arm_left.yaml.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..config import config_dir, package_data_dirs
from ..errors import ProbeMDEError
from .arm_config import DEFAULT_ARMS, ArmConfig, TubeConfig, load_arm_config

ROOT_LINK = "endoscope_tip"
CAMERA_LINK = "camera_optical"
BASE_LINK = "arm_base"
TIP_LINK = "probe_tip"
TUBE_NAMES = ("outer", "inner")


def base_link(cfg: ArmConfig) -> str:
    """The arm's base frame (working-channel exit): arm_base with the arm's link prefix."""
    return cfg.link_prefix + BASE_LINK


def tip_link(cfg: ArmConfig) -> str:
    """The arm's probe-tip frame: probe_tip with the arm's link prefix."""
    return cfg.link_prefix + TIP_LINK


def urdf_dirs() -> list[Path]:
    """Where an arm's URDF is looked up, in order: urdf/ next to the config/ directory (a checkout, or a copy of
    both), then the package's own urdf/ (the checkout's, or the installed share/probemde_core/urdf), so a
    PROBEMDE_CONFIG_DIR copy of config/ alone still finds the shipped URDFs."""
    return list(dict.fromkeys([config_dir().parent / "urdf", *package_data_dirs("urdf")]))


def urdf_path(cfg: ArmConfig) -> Path:
    """urdf/<cfg.urdf> in the first of urdf_dirs() that holds it (the first, next to config/, if none does)."""
    dirs = urdf_dirs()
    return next((d / cfg.urdf for d in dirs if (d / cfg.urdf).is_file()), dirs[0] / cfg.urdf)


def urdf_missing(cfg: ArmConfig) -> str:
    """Why an arm's URDF cannot be found: where it was looked for, and how to write it."""
    return (f"arm URDF '{cfg.urdf}' is in none of {', '.join(map(str, urdf_dirs()))}; write it with "
            "python -m probemde_core.arm (next to the config/ directory)")


def chord_length_m(curvature_per_m: float, arc_m: float, segments: int) -> float:
    """Chord of one of ``segments`` equal sub-arcs of an arc of length ``arc_m``."""
    if curvature_per_m == 0:
        return arc_m / segments
    return 2.0 * math.sin(curvature_per_m * arc_m / (2 * segments)) / curvature_per_m


def tube_joint_names(name: str, tube: TubeConfig, prefix: str = "") -> list[str]:
    """Movable joints of one tube, base to tip."""
    names = [f"{name}_rotation", f"{name}_translation", f"{name}_bend_0"]
    for k in range(1, tube.segments + 1):
        names += [f"{name}_chord_{k}", f"{name}_bend_{k}"]
    return [prefix + n for n in names]


def joint_names(cfg: ArmConfig) -> list[str]:
    """All movable joints, base to tip (with the arm's link prefix): the order of the joint vector."""
    p = cfg.link_prefix
    return tube_joint_names("outer", cfg.outer, p) + tube_joint_names("inner", cfg.inner, p)


def _link(name: str, sphere_radius_m: float | None = None) -> str:
    """A link; with a radius, a sphere visual of the tube there (viewers draw the backbone's nodes as beads)."""
    if sphere_radius_m is None:
        return f'  <link name="{name}"/>\n'
    return (f'  <link name="{name}">\n    <visual>\n'
            f'      <geometry><sphere radius="{sphere_radius_m:.9g}"/></geometry>\n'
            f'      <material name="nitinol"><color rgba="0.75 0.75 0.8 1"/></material>\n    </visual>\n  </link>\n')


def _joint(name: str, kind: str, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None,
           limits=None, velocity=None) -> str:
    f = lambda v: " ".join(f"{x:.9g}" for x in v)  # noqa: E731
    s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    s += f'    <origin xyz="{f(xyz)}" rpy="{f(rpy)}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{f(axis)}"/>\n'
    if limits is not None:
        s += (f'    <limit lower="{limits[0]:.9g}" upper="{limits[1]:.9g}" effort="1" '
              f'velocity="{velocity:.9g}"/>\n')
    return s + "  </joint>\n"


def _tube(name: str, tube: TubeConfig, parent: str, rot_limits, cfg: ArmConfig) -> tuple[str, str]:
    """URDF text of one tube starting at ``parent``; returns (text, tip link name)."""
    n = tube.segments
    ext_max = tube.extension_limits_m[1]
    straight_max = max(0.0, ext_max - tube.curved_length_m)
    arc_max = min(ext_max, tube.curved_length_m)
    angle_max = tube.curvature_per_m * arc_max
    chord_max = chord_length_m(tube.curvature_per_m, arc_max, n)
    # velocity limits in joint space follow from the actuator limits through the mapping's slopes
    v_rot, v_tr = cfg.speeds.rotation_rad_s, cfg.speeds.translation_m_s
    kv = tube.curvature_per_m * v_tr
    text, prev = "", parent
    v_turn = v_rot if name == "outer" else 2 * v_rot
    name = cfg.link_prefix + name
    chain = [(f"{name}_rotation", "revolute", (0, 0, 1), rot_limits, v_turn),
             (f"{name}_translation", "prismatic", (0, 0, 1), (0.0, straight_max), v_tr),
             (f"{name}_bend_0", "revolute", (0, 1, 0), (0.0, angle_max / (2 * n)), kv / (2 * n))]
    for k in range(1, n + 1):
        half = k == n
        chain += [(f"{name}_chord_{k}", "prismatic", (0, 0, 1), (0.0, chord_max), v_tr / n),
                  (f"{name}_bend_{k}", "revolute", (0, 1, 0),
                   (0.0, angle_max / ((2 if half else 1) * n)), kv / ((2 if half else 1) * n))]
    for jname, kind, axis, lim, vel in chain:
        child = f"{name}_tip" if jname == chain[-1][0] else f"{jname}_link"
        text += _link(child, None if "_bend_" in jname else tube.outer_diameter_m / 2)   # bends turn in place
        text += _joint(jname, kind, prev, child, axis=axis, limits=lim, velocity=vel)
        prev = child
    return text, prev


def generate_urdf(cfg: ArmConfig) -> str:
    """The URDF text for ``cfg`` (deterministic: the committed file must equal this)."""
    e, p = cfg.endoscope, cfg.link_prefix
    o_lo, o_hi = cfg.outer.rotation_limits_rad
    i_lo, i_hi = cfg.inner.rotation_limits_rad
    robot = "virtuoso_arm" if not p else f"virtuoso_arm_{cfg.name}"
    out = ['<?xml version="1.0"?>\n',
           f"<!-- Generated by `python -m probemde_core.arm` from the {cfg.name} arm's config in config/: do not "
           "edit by hand.\n",
           f"     Endoscope + the {cfg.name} Virtuoso-style concentric-tube arm (link prefix '{p}'). Arcs are chains "
           "of small\n",
           "     revolute joints; joint values come from probemde_core.arm.kinematics.actuators_to_joints (no "
           "<mimic>). -->\n",
           f'<robot name="{robot}">\n']
    out.append(_link(ROOT_LINK))
    out.append(_link(CAMERA_LINK))
    out.append(_joint("camera_optical_joint", "fixed", ROOT_LINK, CAMERA_LINK,
                      rpy=(-math.pi / 2, 0.0, -math.pi / 2)))
    out.append(_link(base_link(cfg)))
    out.append(_joint(f"{p}arm_base_joint", "fixed", CAMERA_LINK, base_link(cfg), xyz=e.arm_base_xyz_m))
    out.append(_link(f"{p}channel_exit"))
    out.append(_joint(f"{p}clearance_tilt", "fixed", base_link(cfg), f"{p}channel_exit",
                      rpy=(0.0, math.radians(e.clearance_tilt_deg), 0.0)))
    text, tip = _tube("outer", cfg.outer, f"{p}channel_exit", (o_lo, o_hi), cfg)
    out.append(text)
    # the inner tube's rotation joint is its rotation relative to the outer tube
    text, tip = _tube("inner", cfg.inner, tip, (i_lo - o_hi, i_hi - o_lo), cfg)
    out.append(text)
    out.append(_link(tip_link(cfg)))
    out.append(_joint(f"{p}probe_wire", "fixed", tip, tip_link(cfg), xyz=(0.0, 0.0, cfg.probe_wire.length_m)))
    out.append("</robot>\n")
    return "".join(out)


def system_urdf(cfgs: list[ArmConfig]) -> str:
    """One URDF of the endoscope with every arm of ``cfgs`` (their committed URDFs merged; the endoscope's links
    once): what /robot_description carries, so robot_state_publisher or Foxglove can draw all arms."""
    import xml.etree.ElementTree as ET

    if not cfgs:
        raise ProbeMDEError("system_urdf needs at least one arm")
    robot = ET.Element("robot", name="virtuoso" if len(cfgs) > 1 else "virtuoso_arm")
    seen: set[tuple[str, str]] = set()
    for cfg in cfgs:
        path = urdf_path(cfg)
        if not path.is_file():
            raise ProbeMDEError(urdf_missing(cfg))
        try:
            root = ET.fromstring(path.read_text())
        except (OSError, ET.ParseError) as exc:
            raise ProbeMDEError(f"cannot read the URDF {path}: {exc}") from None
        for element in root:
            key = (element.tag, element.get("name", ""))
            if key not in seen:
                seen.add(key)
                robot.append(element)
    ET.indent(robot)
    names = ", ".join(c.name for c in cfgs)
    return (f'<?xml version="1.0"?>\n<!-- The endoscope with the {names} arm(s): probemde_core.arm.urdf.system_urdf '
            f"of urdf/. -->\n{ET.tostring(robot, encoding='unicode')}\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write urdf/<name> of every arm from its config in config/ "
                                                 f"({', '.join(DEFAULT_ARMS)}).")
    parser.add_argument("--check", action="store_true", help="only check the committed URDFs are up to date")
    args = parser.parse_args(argv)
    stale = 0
    for name in DEFAULT_ARMS:
        cfg = load_arm_config(name)
        path, text = urdf_path(cfg), generate_urdf(cfg)
        if args.check:
            if not path.is_file() or path.read_text() != text:
                print(f"{path} is out of date with config/{name}; run python -m probemde_core.arm")
                stale += 1
            else:
                print(f"{path} is up to date")
            continue
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError as exc:
            raise ProbeMDEError(f"cannot write {path}: {exc.strerror}") from None
        print(f"wrote {path}")
    return 1 if stale else 0

