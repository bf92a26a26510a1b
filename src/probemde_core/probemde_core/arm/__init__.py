"""Simulated Virtuoso concentric-tube arms (right and left of the optic) with a capacitance touch probe (paper,
"Experimental Setup").

- ``config``: ArmConfig from config/arm.yaml (right arm) and config/arm_left.yaml (left: extends arm.yaml with
  mirrored overrides); dimensions, limits, speeds, sensor, safety, validated; ``load_arm_configs()`` for both.
- ``urdf``: writes urdf/virtuoso_arm.urdf and urdf/virtuoso_arm_left.urdf (camera_optical -> [left_]arm_base ->
  tubes -> [left_]probe_tip).
- ``kinematics``: pytorch-kinematics chain, actuator -> joint mapping, actuator Jacobian, DLS IK.
- ``workspace``: reachable set, IK seeds, ``reachability_mask(camera, depth_m, cfg or cfgs)`` for planners (the
  union over arms), ``assign_arms`` (which arm a target goes to).
- ``contact``: capacitance signal and threshold + debounce detection.
- ``safety``: penetration stop and joint-limit checks.
- ``body``: the tube bodies' limit in a known tissue (``seen_tissue`` of a predicted depth); the body-check functions
  take that tissue with no default, ``NO_BODY_CHECK`` being the explicit choice to skip it.
- ``probe``: ``probe(scene, camera, pixel, tissue=...)`` -> ProbeResult (the controller and the simulated arm).
- ``touch``: ``ArmTouch``, the arms as a touch sensor (targets to arms, batches in travel order);
  ``iter_probe_batch``, a batch one probe per step (``batch.SteppedBatch``: the live arm driver's, cancellable).
- ``tissue_map``: whether a predicted map may be the tissue the bodies are checked against (else no probing).
- sensing.arm_sensor: ``ArmSensor``, the touch sensor whose touches are arm probes.
"""
from importlib import import_module

from .arm_config import DEFAULT_ARMS, ArmConfig, load_arm_config, load_arm_configs

#: the exports that need torch / pytorch_kinematics, imported on first use: ``probemde_core.arm.arm_config`` (and a
#: CLI that only parses --arms) stays light
_LAZY = {**dict.fromkeys(("CapacitanceSensor", "contact_signal_pf", "detect_contact"), "contact"),
         **dict.fromkeys(("ArmKinematics", "IKResult", "actuators_to_joints", "arm_kinematics"), "kinematics"),
         # not the function ``probe``: ``probemde_core.arm.probe`` is its module (probe.probe), or the name would
         # mean the function before the module's first import and the module after it
         **dict.fromkeys(("STATUSES", "ProbeResult", "SimulatedArm", "ground_truth_depth"), "probe"),
         "ArmTouch": "touch",
         **dict.fromkeys(("Workspace", "arm_workspace", "assign_arms", "reachability_mask",
                             "predicted_reachability_mask"), "workspace")}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ArmConfig", "DEFAULT_ARMS", "load_arm_config", "load_arm_configs", "assign_arms",
           "CapacitanceSensor", "contact_signal_pf", "detect_contact",
           "ArmKinematics", "IKResult", "actuators_to_joints", "arm_kinematics", "STATUSES", "ArmTouch",
           "ProbeResult", "SimulatedArm", "ground_truth_depth", "Workspace",
           "arm_workspace", "reachability_mask", "predicted_reachability_mask"]
