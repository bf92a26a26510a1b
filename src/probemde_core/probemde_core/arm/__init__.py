"""Simulated Virtuoso concentric-tube arm with a capacitance touch probe (paper, "Experimental Setup").

- ``config``: ArmConfig from config/arm.yaml (dimensions, limits, speeds, sensor, safety), validated.
- ``urdf``: writes urdf/virtuoso_arm.urdf (camera_optical -> arm_base -> tubes -> probe_tip).
- ``kinematics``: pytorch-kinematics chain, actuator -> joint mapping, actuator Jacobian, DLS IK.
- ``workspace``: reachable set, IK seeds, ``reachability_mask(camera, depth_m)`` for planners.
- ``contact``: capacitance signal and threshold + debounce detection.
- ``safety``: penetration stop and joint-limit checks.
- ``probe``: ``probe(scene, camera, pixel)`` -> ProbeResult, and ``ArmTouch``, the arm as a touch sensor.
- ``world``: ``ArmWorld``, the benchmark's world whose touches are arm probes.
"""
from .config import ArmConfig, load_arm_config
from .contact import CapacitanceSensor, contact_signal_pf, detect_contact
from .kinematics import ArmKinematics, IKResult, actuators_to_joints, arm_kinematics
from .probe import STATUSES, ArmTouch, ProbeResult, SimulatedArm, ground_truth_depth, probe
from .workspace import Workspace, arm_workspace, reachability_mask

__all__ = ["ArmConfig", "load_arm_config", "CapacitanceSensor", "contact_signal_pf", "detect_contact",
           "ArmKinematics", "IKResult", "actuators_to_joints", "arm_kinematics", "STATUSES", "ArmTouch",
           "ProbeResult", "SimulatedArm", "ground_truth_depth", "probe", "Workspace",
           "arm_workspace", "reachability_mask"]
