# The left-hand arm of the Virtuoso Endoscopy System: the same tubes, actuators, sensor and safety limits as the
# right-hand arm in config/arm.yaml, in the mirror-image working channel on the other side of the optic (mirrored
# across the camera's y-z plane: channel exit at -x, clearance tilt away from the optical axis toward -x).
# Only the differences are written here; every other value comes from arm.yaml (load_arm_config resolves
# `extends`, and each key in `overrides` must exist there). The URDF urdf/virtuoso_arm_left.urdf is generated
# from this file (python -m probemde_core.arm); its links and joints carry the prefix left_ (left_arm_base ...
# left_probe_tip), the camera frames endoscope_tip / camera_optical are shared with the right arm.

extends: arm.yaml
overrides:
  name: left
  link_prefix: left_
  urdf: virtuoso_arm_left.urdf
  endoscope.arm_base_xyz_m: [-0.0035, 0.0005, 0.0]
  endoscope.clearance_tilt_deg: -5.0   # rotation about camera y: negative tilts the channel toward -x
