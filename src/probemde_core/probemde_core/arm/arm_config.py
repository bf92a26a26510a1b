"""The arms' parameters (config/arm.yaml, config/arm_left.yaml) as typed, validated dataclasses, SI units throughout.

A config file either holds every section (config/arm.yaml) or names another it ``extends`` plus dotted-key
``overrides`` (config/arm_left.yaml: the mirror image of the right-hand arm), so two arms do not duplicate values.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Sequence

from omegaconf import OmegaConf
from omegaconf import errors as oc_errors

from ..config import config_dir, load_yaml
from ..errors import ProbeMDEError


@dataclass(frozen=True)
class TubeConfig:
    """One pre-curved nitinol tube: curved distal section, straight proximal part, actuator limits."""

    curvature_per_m: float
    curved_length_m: float
    extension_limits_m: tuple[float, float]
    rotation_limits_rad: tuple[float, float]
    outer_diameter_m: float
    segments: int


@dataclass(frozen=True)
class EndoscopeConfig:
    arm_base_xyz_m: tuple[float, float, float]
    clearance_tilt_deg: float


@dataclass(frozen=True)
class ProbeWireConfig:
    length_m: float
    diameter_m: float


@dataclass(frozen=True)
class SpeedConfig:
    rotation_rad_s: float
    translation_m_s: float
    trace_speed_m_s: float
    approach_speed_m_s: float
    control_rate_hz: float


@dataclass(frozen=True)
class SensorConfig:
    baseline_pf: float
    contact_step_pf: float
    transition_width_m: float
    indentation_m: float
    noise_std_pf: float
    noise_clip_sigma: float
    drift_rate_pf_s: float
    threshold_pf: float
    debounce_samples: int
    tare_samples: int
    depth_offset_m: float


@dataclass(frozen=True)
class EncoderConfig:
    rotation_std_rad: float
    translation_std_m: float


@dataclass(frozen=True)
class ModelErrorConfig:
    curvature_rel_std: float
    base_offset_std_m: float
    base_rotation_std_deg: float


@dataclass(frozen=True)
class SafetyConfig:
    max_penetration_m: float
    max_advance_after_crossing_m: float
    max_body_penetration_m: float
    body_margin_m: float
    body_margin_std: float
    free_radius_m: float
    unseen_clearance_m: float
    unseen_tissue: str


@dataclass(frozen=True)
class ProbingConfig:
    min_depth_m: float
    max_range_m: float
    waypoint_spacing_m: float
    max_cross_track_m: float
    max_duration_s: float
    standoff_m: float
    transit_clearance_m: float
    park_backoff_m: float


@dataclass(frozen=True)
class IKConfig:
    iterations: int
    damping_m: float
    tolerance_m: float
    seeds: int
    length_scale_m: float
    nullspace_gain: float


@dataclass(frozen=True)
class ReachabilityConfig:
    grid_m: float
    samples: tuple[int, int, int]
    ray_step_m: float
    depth_margin_m: float
    min_run_m: float


@dataclass(frozen=True)
class ArmConfig:
    """Everything that defines one simulated arm; hashable, so kinematics can be cached per config.

    ``name`` identifies the arm ('right', 'left'); ``link_prefix`` is put before every link and joint name of the
    arm in its URDF and JointState ('' for the right arm, whose names are the public ``arm_base``, ``probe_tip``).
    """

    urdf: str
    endoscope: EndoscopeConfig
    outer: TubeConfig
    inner: TubeConfig
    probe_wire: ProbeWireConfig
    speeds: SpeedConfig
    sensor: SensorConfig
    encoder: EncoderConfig
    model_error: ModelErrorConfig
    safety: SafetyConfig
    probing: ProbingConfig
    ik: IKConfig
    reachability: ReachabilityConfig
    name: str = "right"
    link_prefix: str = ""
    source: str = field(default="config/arm.yaml", compare=False)

    @property
    def tubes(self) -> tuple[TubeConfig, TubeConfig]:
        return self.outer, self.inner

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.speeds.control_rate_hz

    def replace(self, **sections: Any) -> "ArmConfig":
        """A copy with whole sections or dotted fields replaced, e.g. replace(**{'sensor.noise_std_pf': 0.1})."""
        return arm_config_from_dict(_apply_overrides(to_dict(self), sections, self.source),
                                    source=self.source + " (modified)")


#: how a controller models tissue outside the camera's view (safety.unseen_tissue): 'nearest', the nearest seen
#: surface (less safety.unseen_clearance_m); 'wall', also the wall at the view's border continued beside the lens
UNSEEN_TISSUE = ("nearest", "wall")
#: top-level string keys of an arm config besides its sections
TOP_LEVEL_KEYS = ("urdf", "name", "link_prefix")
#: the arms of the Virtuoso system, one on each side of the optic: the right-hand arm first
DEFAULT_ARMS = ("arm.yaml", "arm_left.yaml")
#: the CLI's --arms choices -> config files
ARM_SELECTIONS = {"right": ("arm.yaml",), "left": ("arm_left.yaml",), "both": DEFAULT_ARMS}


def _build(cls, data: Any, where: str):
    if not isinstance(data, dict):
        raise ProbeMDEError(f"arm config: '{where}' must be a mapping")
    names = {f.name for f in fields(cls) if f.name != "source"}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ProbeMDEError(f"arm config: unknown key(s) {', '.join(unknown)} in '{where}'")
    kwargs = {}
    for f in fields(cls):
        if f.name == "source":
            continue
        if f.name not in data:
            raise ProbeMDEError(f"arm config: '{where}.{f.name}' is missing")
        v = data[f.name]
        t = str(f.type)
        try:
            if t.startswith("tuple"):
                v = tuple(int(x) if "int" in t else float(x) for x in v)
            elif t == "int":
                v = int(v)
            elif t == "float":
                v = float(v)
            elif t == "str":
                v = str(v)
        except (TypeError, ValueError):
            raise ProbeMDEError(f"arm config: '{where}.{f.name}' has the wrong type ({v!r})") from None
        kwargs[f.name] = v
    return cls(**kwargs)


def arm_config_from_dict(data: dict[str, Any], source: str = "<dict>") -> ArmConfig:
    """Build and validate an ArmConfig from the YAML layout (tubes.outer / tubes.inner etc.)."""
    if not isinstance(data, dict):
        raise ProbeMDEError("arm config must be a mapping")
    d = dict(data)
    tubes = d.pop("tubes", None)
    if not isinstance(tubes, dict) or set(tubes) != {"outer", "inner"}:
        raise ProbeMDEError("arm config: 'tubes' must hold exactly 'outer' and 'inner'")
    sections = {
        "endoscope": EndoscopeConfig, "probe_wire": ProbeWireConfig, "speeds": SpeedConfig,
        "sensor": SensorConfig, "encoder": EncoderConfig, "model_error": ModelErrorConfig,
        "safety": SafetyConfig, "probing": ProbingConfig, "ik": IKConfig, "reachability": ReachabilityConfig,
    }
    unknown = sorted(set(d) - set(sections) - set(TOP_LEVEL_KEYS))
    if unknown:
        hint = " ('extends' is only read from a file: load_arm_config)" if "extends" in unknown else ""
        raise ProbeMDEError(f"arm config ({source}): unknown section(s) {', '.join(unknown)}{hint}")
    for key in TOP_LEVEL_KEYS:
        if key not in d:
            raise ProbeMDEError(f"arm config ({source}): '{key}' is missing")
        if not isinstance(d[key], str):
            raise ProbeMDEError(f"arm config ({source}): '{key}' must be a string, got {d[key]!r}")
    built = {k: _build(cls, d.get(k), k) for k, cls in sections.items()}
    cfg = ArmConfig(urdf=d["urdf"], name=d["name"], link_prefix=d["link_prefix"],
                    outer=_build(TubeConfig, tubes["outer"], "tubes.outer"),
                    inner=_build(TubeConfig, tubes["inner"], "tubes.inner"), source=source, **built)
    validate(cfg)
    return cfg


def load_arm_config(name: str = "arm.yaml", directory: Path | None = None) -> ArmConfig:
    """Read and validate config/<name> (or ``directory``/<name>), resolving ``extends`` / ``overrides``."""
    source = f"config/{name}" if directory is None else str(Path(directory) / name)
    return arm_config_from_dict(resolve_arm_yaml(name, directory), source=source)


def load_arm_configs(names: Sequence[str] = DEFAULT_ARMS, directory: Path | None = None) -> tuple[ArmConfig, ...]:
    """The configs of several arms of one system, checked to have distinct names, link prefixes and URDF files."""
    if isinstance(names, str):
        names = (names,)
    if not names:
        raise ProbeMDEError("at least one arm config is needed")
    cfgs = tuple(load_arm_config(n, directory) for n in names)
    for what in ("name", "link_prefix", "urdf"):
        values = [getattr(c, what) for c in cfgs]
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ProbeMDEError(f"arm configs {', '.join(names)} share the {what} {dup[0]!r}: each arm needs its own")
    return cfgs


def arm_selection(choice: str) -> tuple[str, ...]:
    """Config files of an arm selection 'right', 'left' or 'both' (the CLI's --arms)."""
    try:
        return ARM_SELECTIONS[choice]
    except KeyError:
        raise ProbeMDEError(f"arms must be one of {', '.join(ARM_SELECTIONS)}, got '{choice}'") from None


def resolve_arm_yaml(name: str, directory: Path | None = None, _chain: tuple[str, ...] = ()) -> dict[str, Any]:
    """The full YAML layout of config/<name>: a file with ``extends: BASE`` is BASE's layout with its
    ``overrides`` (dotted keys such as ``endoscope.clearance_tilt_deg``, or ``outer.curvature_per_m`` for a tube)
    applied; every overridden key must exist in the base. Chains of extends are followed; cycles are an error."""
    if name in _chain:
        raise ProbeMDEError(f"arm config: 'extends' cycle {' -> '.join((*_chain, name))}")
    folder = config_dir() if directory is None else Path(directory)
    data = load_yaml(name, folder)
    if "extends" not in data:
        return data
    where = str(folder / name) if directory is not None else f"config/{name}"
    extra = sorted(set(data) - {"extends", "overrides"})
    if extra:
        raise ProbeMDEError(f"arm config ({where}): a config that extends another holds only 'extends' and "
                            f"'overrides'; unknown key(s) {', '.join(extra)}")
    base_name = data["extends"]
    if not isinstance(base_name, str) or not base_name:
        raise ProbeMDEError(f"arm config ({where}): 'extends' must name a file in config/, got {base_name!r}")
    if not (folder / base_name).is_file():
        raise ProbeMDEError(f"arm config ({where}) extends '{base_name}', which does not exist in {folder}")
    base = resolve_arm_yaml(base_name, directory, (*_chain, name))
    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ProbeMDEError(f"arm config ({where}): 'overrides' must be a mapping of dotted keys to values")
    return _apply_overrides(base, overrides, where)


def _apply_overrides(base: dict[str, Any], overrides: dict[str, Any], where: str) -> dict[str, Any]:
    """A copy of ``base`` with each dotted key replaced (OmegaConf in struct mode: a key the base lacks is a
    ProbeMDEError naming it); a section given as a mapping is merged field by field."""
    out = OmegaConf.create(base)
    OmegaConf.set_struct(out, True)
    for key, value in overrides.items():
        if not isinstance(key, str) or not key:
            raise ProbeMDEError(f"arm config ({where}): override keys are dotted names, got {key!r}")
        path = f"tubes.{key}" if key.split(".")[0] in ("outer", "inner") else key
        if OmegaConf.is_dict(OmegaConf.select(out, path)) and not isinstance(value, dict):
            raise ProbeMDEError(f"arm config ({where}): override '{key}' replaces a section; give its "
                                "fields as dotted keys instead")
        try:
            OmegaConf.update(out, path, value, merge=True)
        except (oc_errors.ConfigKeyError, oc_errors.ConfigAttributeError) as exc:
            raise ProbeMDEError(f"arm config ({where}): override '{key}' names no key of the base config "
                                f"('{exc.full_key or key}' does not exist)") from None
    return OmegaConf.to_container(out, resolve=False)


def to_dict(cfg: ArmConfig) -> dict[str, Any]:
    """The YAML layout of a config (inverse of arm_config_from_dict)."""

    def plain(obj):
        if is_dataclass(obj):
            return {f.name: plain(getattr(obj, f.name)) for f in fields(obj) if f.name != "source"}
        if isinstance(obj, tuple):
            return list(obj)
        return obj

    d = plain(cfg)
    d["tubes"] = {"outer": d.pop("outer"), "inner": d.pop("inner")}
    return d


def detection_band_m(cfg: ArmConfig) -> tuple[float, float]:
    """Shallowest and deepest penetration (m) at which the first sample can cross the threshold.

    Noise is clipped at noise_clip_sigma (in the tare and in each sample) and drift is bounded by
    drift_rate * max_duration, so the signal crosses the threshold only while the tip is between these
    two penetration depths.
    """
    s = cfg.sensor
    noise = 2.0 * s.noise_std_pf * s.noise_clip_sigma
    drift = s.drift_rate_pf_s * cfg.probing.max_duration_s
    hi = (s.threshold_pf + noise + drift) / s.contact_step_pf
    lo = (s.threshold_pf - noise - drift) / s.contact_step_pf
    logit = lambda x: math.log(x / (1.0 - x))  # noqa: E731
    return (s.indentation_m + s.transition_width_m * logit(lo),
            s.indentation_m + s.transition_width_m * logit(hi))


def max_step_m(cfg: ArmConfig) -> float:
    """Largest nominal tip motion between two sensor samples."""
    return max(cfg.speeds.trace_speed_m_s, cfg.speeds.approach_speed_m_s) * cfg.control_dt_s


def validate(cfg: ArmConfig) -> None:
    """Raise ProbeMDEError naming the first parameter that is out of range or breaks the safety bound."""
    def need(ok: bool, msg: str) -> None:
        if not ok:
            raise ProbeMDEError(f"arm config ({cfg.source}): {msg}")

    need(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", cfg.name) is not None,
         f"name must be an identifier such as 'right' or 'left', got {cfg.name!r}")
    need(re.fullmatch(r"([A-Za-z][A-Za-z0-9_]*_)?", cfg.link_prefix) is not None,
         f"link_prefix must be '' or an identifier ending in '_' such as 'left_', got {cfg.link_prefix!r}")
    need(cfg.urdf.endswith(".urdf") and "/" not in cfg.urdf,
         f"urdf must be a file name ending in .urdf, got {cfg.urdf!r}")
    for name, t in (("outer", cfg.outer), ("inner", cfg.inner)):
        lo, hi = t.extension_limits_m
        need(t.curvature_per_m >= 0, f"tubes.{name}.curvature_per_m must be >= 0")
        need(0 <= lo < hi <= 0.3, f"tubes.{name}.extension_limits_m must satisfy 0 <= lo < hi <= 0.3 m")
        need(t.curved_length_m > 0, f"tubes.{name}.curved_length_m must be positive")
        rlo, rhi = t.rotation_limits_rad
        need(rlo <= -math.pi and rhi >= math.pi,
             f"tubes.{name}.rotation_limits_rad must cover at least [-pi, pi] (the workspace is tabulated "
             "as a solid of revolution)")
        need(1 <= t.segments <= 64, f"tubes.{name}.segments must be in [1, 64]")
        need(t.outer_diameter_m > 0, f"tubes.{name}.outer_diameter_m must be positive")
    need(cfg.outer.extension_limits_m[0] == 0 and cfg.inner.extension_limits_m[0] == 0,
         "extension limits must start at 0 (home = tubes retracted)")
    sp = cfg.speeds
    need(min(sp.rotation_rad_s, sp.translation_m_s, sp.trace_speed_m_s, sp.approach_speed_m_s,
             sp.control_rate_hz) > 0, "speeds must be positive")
    s = cfg.sensor
    need(s.contact_step_pf > 0 and s.transition_width_m > 0 and s.indentation_m >= 0,
         "sensor contact_step_pf and transition_width_m must be positive, indentation_m >= 0")
    need(s.noise_std_pf >= 0 and s.noise_clip_sigma > 0 and s.drift_rate_pf_s >= 0, "sensor noise/drift must be >= 0")
    need(s.debounce_samples >= 1 and s.tare_samples >= 1, "sensor debounce_samples and tare_samples must be >= 1")
    need(0 <= s.depth_offset_m < cfg.probing.min_depth_m,
         "sensor.depth_offset_m must be >= 0 and below probing.min_depth_m")
    noise = 2.0 * s.noise_std_pf * s.noise_clip_sigma
    drift = s.drift_rate_pf_s * cfg.probing.max_duration_s
    need(0 < s.threshold_pf - noise - drift and s.threshold_pf + noise + drift < s.contact_step_pf,
         "sensor.threshold_pf must exceed clipped noise + drift over probing.max_duration_s (no false "
         "contacts in free space) and stay below contact_step_pf minus them (contact is always felt)")
    need(cfg.encoder.rotation_std_rad >= 0 and cfg.encoder.translation_std_m >= 0, "encoder noise must be >= 0")
    me = cfg.model_error
    need(min(me.curvature_rel_std, me.base_offset_std_m, me.base_rotation_std_deg) >= 0, "model_error must be >= 0")
    sf = cfg.safety
    need(sf.max_penetration_m > 0 and sf.max_advance_after_crossing_m > 0, "safety limits must be positive")
    need(0 <= sf.max_body_penetration_m <= 0.005, "safety.max_body_penetration_m must be in [0, 0.005] m")
    need(0 <= sf.body_margin_m <= 0.005, "safety.body_margin_m must be in [0, 0.005] m")
    need(0 <= sf.body_margin_std <= 10, "safety.body_margin_std must be in [0, 10]")
    need(0 <= sf.free_radius_m <= 0.005, "safety.free_radius_m must be in [0, 0.005] m")
    need(0 <= sf.unseen_clearance_m <= 0.005, "safety.unseen_clearance_m must be in [0, 0.005] m")
    need(sf.unseen_tissue in UNSEEN_TISSUE, f"safety.unseen_tissue must be one of {', '.join(UNSEEN_TISSUE)}")
    _, deepest = detection_band_m(cfg)
    need(s.debounce_samples * max_step_m(cfg) <= sf.max_advance_after_crossing_m,
         "the debounce needs more travel than safety.max_advance_after_crossing_m allows")
    need(deepest + sf.max_advance_after_crossing_m + max_step_m(cfg) <= sf.max_penetration_m,
         f"safety.max_penetration_m={sf.max_penetration_m} is smaller than the deepest detection "
         f"({deepest:.6f} m) + max_advance_after_crossing_m + one control step: the limit could be broken")
    p = cfg.probing
    need(0 <= p.min_depth_m < p.max_range_m, "probing needs 0 <= min_depth_m < max_range_m")
    need(p.waypoint_spacing_m > 0 and p.max_cross_track_m > 0 and p.max_duration_s > 0,
         "probing spacing, cross-track and duration must be positive")
    need(0 <= p.standoff_m <= p.max_range_m, "probing.standoff_m must be in [0, max_range_m]")
    need(0 <= p.transit_clearance_m <= 0.01, "probing.transit_clearance_m must be in [0, 0.01] m")
    need(0 < p.park_backoff_m <= p.max_range_m, "probing.park_backoff_m must be in (0, max_range_m]")
    need(cfg.ik.iterations >= 1 and cfg.ik.seeds >= 1 and cfg.ik.tolerance_m > 0 and cfg.ik.damping_m > 0
         and cfg.ik.length_scale_m > 0, "ik parameters must be positive")
    r = cfg.reachability
    need(r.grid_m > 0 and r.ray_step_m > 0 and r.depth_margin_m >= 0 and r.min_run_m >= 0 and min(r.samples) >= 2,
         "reachability parameters must be positive (samples >= 2)")
