# Simulated Virtuoso-style concentric-tube arm with a capacitance touch probe (paper, "Experimental Setup").
#
# The right-hand arm of the Virtuoso Endoscopy System (Virtuoso Surgical, Nashville TN), which has two: nitinol
# concentric tubes deployed through a working channel of a rigid endoscope for central-airway-obstruction (CAO) work, with a
# capacitance touch-sensing probe wire at the tip (Kumar et al., Hamlyn 2025). Values are approximate and
# representative, taken from the concentric-tube literature (Webster & Jones 2010 constant-curvature review;
# Dupont et al. 2010 / Rucker et al. 2010 tube mechanics; Swaney et al. and Gafford et al. on the Virtuoso
# transbronchial / CAO arms; the Virtuoso VES user manual for speeds) rather than measured on a device.
# SI units throughout: metres, radians, seconds. The URDF urdf/virtuoso_arm.urdf is generated from this file
# (python -m probemde_core.arm) and a test checks the two agree. config/arm_left.yaml extends this file with
# the left-hand arm (its mirror image across the camera's y-z plane).

name: right                        # which arm this is (ProbeResult.arm, logs, --arms)
link_prefix: ""                    # put before every link / joint name of this arm (the right arm: none, so its
                                   # frames are the public arm_base ... probe_tip and /arm/joint_states names)
urdf: virtuoso_arm.urdf            # file name inside urdf/ at the repository root

endoscope:
  # Working-channel exit (frame arm_base) relative to camera_optical: a ~8.5 mm rigid sheath with the
  # camera optic at the centre and the arm channels ~3.5 mm to either side (Virtuoso sheath layout,
  # approximate); this is the right-hand arm (+x), exit a little below the optic (+y) and flush with it.
  arm_base_xyz_m: [0.0035, 0.0005, 0.0]
  # Clearance angle: the channel exit is angled away from the optical axis so the tubes clear the lens
  # rim and the near field of view before their pre-curvature brings them back in (a few degrees).
  clearance_tilt_deg: 5.0

tubes:
  # Outer tube: ~1.9 mm OD superelastic nitinol with a pre-curved distal section. Straightening it in the
  # channel strains it by (OD/2) * kappa = 3.8 %, inside nitinol's usual <= 4-6 % design limit; curvature
  # radii of 20-60 mm are typical of transbronchial / CAO concentric-tube designs.
  outer:
    curvature_per_m: 40.0          # kappa = 1 / 25 mm
    curved_length_m: 0.030         # pre-curved distal section; the rest of the tube is straight
    extension_limits_m: [0.0, 0.040]    # exposed length beyond the channel exit (translation stage)
    rotation_limits_rad: [-4.712, 4.712] # +/- 270 deg: limits wind-up of the probe wire and its lead
    outer_diameter_m: 0.0019
    segments: 8                    # revolute joints the URDF uses to represent the arc
  # Inner tube: ~1.2 mm OD nitinol, tighter curvature (radius 15 mm, 4 % strain), extends from the outer tip.
  inner:
    curvature_per_m: 66.7          # kappa = 1 / 15 mm
    curved_length_m: 0.025
    extension_limits_m: [0.0, 0.030]    # exposed length beyond the outer tube's tip
    rotation_limits_rad: [-4.712, 4.712]
    outer_diameter_m: 0.0012
    segments: 8

probe_wire:
  # Electrosurgery/capacitance probe wire running through the inner tube, protruding a fixed 1.5 mm.
  length_m: 0.0015
  diameter_m: 0.0004

speeds:
  # Actuator velocity limits of the motor pack (approximate VES values: tens of degrees per second,
  # a few millimetres per second).
  rotation_rad_s: 1.0              # ~57 deg/s
  translation_m_s: 0.005           # 5 mm/s
  trace_speed_m_s: 0.002           # tip speed along the ray while feeling for tissue (slow, 2 mm/s)
  approach_speed_m_s: 0.005        # tip speed limit on the free-space move from home to the ray
  control_rate_hz: 200.0           # position-control / sensor sampling rate

sensor:
  # Capacitance touch sensor (Kumar et al., Hamlyn 2025): the probe-tissue capacitance jumps when the
  # wire touches moist tissue. Modelled as baseline + drift + noise + a sharp sigmoid in the signed
  # distance, shifted by the indentation soft mucosa undergoes before the electrical contact registers.
  baseline_pf: 10.0                # free-space capacitance (approximate)
  contact_step_pf: 2.0             # rise on contact
  transition_width_m: 0.00002      # 20 um: sigmoid width of the rise (sharp)
  indentation_m: 0.00025           # tissue pushed in by ~0.25 mm before the signal rises
  noise_std_pf: 0.03               # white noise per sample (truncated at noise_clip_sigma)
  noise_clip_sigma: 4.0            # the ADC front end clips outliers; makes the safety bound provable
  drift_rate_pf_s: 0.01            # |slope| bound of the slow baseline drift after taring (uniform +/-)
  threshold_pf: 1.0                # detection threshold above the tared baseline
  debounce_samples: 5              # consecutive samples above threshold to confirm contact (25 ms)
  tare_samples: 20                 # samples averaged at home, in free space, to tare the baseline
  # Calibrated depth offset, subtracted from every sensed depth (the sensed point moves back along its camera
  # ray): the tissue gives way by indentation_m before contact registers, so raw touches read deep. Calibrated
  # on training scenes, whose geometry is known as a phantom's would be: probemde calibrate (the median
  # error of raw touches).
  depth_offset_m: 0.00041          # calibrated 2026-12-20: +0.406 mm (265 contacts, training scenes 0-19)

encoder:
  # Motor encoder / transmission repeatability reflected at the tube base.
  rotation_std_rad: 0.0015         # ~0.09 deg
  translation_std_m: 0.000015      # 15 um

model_error:
  # How far the real arm differs from the nominal model the controller uses: pre-curvature after heat
  # treatment varies by a few percent, and the arm-to-camera calibration is good to ~0.1 mm / ~0.3 deg.
  # Drawn once per simulated arm from its rng; set all to 0 for a perfect model.
  curvature_rel_std: 0.015
  base_offset_std_m: 0.0001
  base_rotation_std_deg: 0.3

safety:
  # The tip may never go deeper than this into tissue (signed distance below -max_penetration_m)
  max_penetration_m: 0.001
  # after the first sample above threshold the tip advances at most this far before it stops
  max_advance_after_crossing_m: 0.0005
  # The tubes' surfaces (everything behind the probe wire) may press at most this far into undeformed tissue,
  # as much as the tip: a graze, as when the tubes rest on mucosa. The controller checks its nominal body on
  # every motion against the tissue it knows (the predicted depth map; arm/body.py) and stops body_margin_m
  # short of the limit, which covers how far the real tubes stray from the nominal model (model_error). A wider
  # margin for the map's error does not hold the limit with predicted maps either: 0.9 mm held on validation, kept
  # 44 % of the contacts and failed on a test block (docs/BENCHMARKS.md, the fourth round).
  max_body_penetration_m: 0.001
  body_margin_m: 0.0003
  # A predicted map's surface may lie nearer than predicted: the controller can check the body against the
  # predicted depth less this many of the ensemble's standard deviations (arm/body.py checked_depth_m). 0: off.
  # No k tried holds the limit on held-out scenes at a cost worth paying: 2 held on validation but kept a third of
  # the contacts and still failed on a test block (docs/BENCHMARKS.md, "The tube-body limit with predicted maps").
  body_margin_std: 0.0
  # Once the tip has crossed the ray deeper than max_penetration_m into the tissue the controller's map shows,
  # without a contact, the map is wrong there: the controller treats the crossed stretch of the ray and everything
  # within this distance of it as free when it checks the body (never with a true map: the tip cannot get there).
  free_radius_m: 0.002
  # What the camera does not see may hold tissue: outside the view, a tube surface is checked as if the tissue lay
  # this much nearer than the nearest surface the map shows (arm/body.py DepthMapTissue).
  unseen_clearance_m: 0.0
  # How tissue outside the view is modelled: 'nearest' (the nearest seen surface, less unseen_clearance_m) or
  # 'wall' (also the wall at the image's border continued toward the lens along the optical axis, as an airway
  # wraps around the endoscope). 'wall' took the attempts past the body limit from 27 to 8 of ~1,600 on 40
  # validation scenes and from 12 to 8 on test block 201450-201479, for 1-2 fewer contacts a scene (BENCHMARKS.md).
  unseen_tissue: wall

probing:
  min_depth_m: 0.002               # rays are traced from this depth on (nothing to feel at the lens)
  max_range_m: 0.050               # give up (no_contact) after tracing this far along the ray
  waypoint_spacing_m: 0.0005       # IK waypoints along the ray; the controller interpolates between them
  max_cross_track_m: 0.0002        # nominal tip may not leave the ray by more than this (else unreachable)
  max_duration_s: 60.0             # a probe that takes longer is aborted (bounds the sensor drift too)
  standoff_m: 0.003                # with a predicted depth (approach 'standoff'), the slow trace starts this far
                                   # along the ray in front of the predicted surface, not at the ray's first
                                   # reachable point: the tubes extend there at approach speed instead
  transit_clearance_m: 0.001       # with transit 'direct', the tubes move from one probe to the next in one joint-
                                   # space line only if the nominal tip and tube surfaces stay this far from the
                                   # known tissue (or no nearer than at either end); else via the channel
  park_backoff_m: 0.003            # with transit 'direct', a probe ends by backing off along its own path to a pose at
                                   # least this much path before the tip first felt tissue (and transit_clearance_m
                                   # clear of the known tissue), and parks there for the next probe

ik:
  iterations: 40                   # damped-least-squares iterations per solve
  damping_m: 0.002                 # DLS damping (in metres of tip motion)
  tolerance_m: 0.00002             # 20 um: solved when the tip is this close to the target
  seeds: 6                         # workspace-table seeds per target for a cold solve
  length_scale_m: 0.01             # translations are scaled by this so rotations and lengths mix well
  nullspace_gain: 0.05             # self-motion step away from joint limits while tracing (0 = off)

reachability:
  # Rotational symmetry about the channel axis: the workspace is a region in (rho, z) of the channel frame,
  # tabulated from a dense sweep of (outer extension, relative rotation, inner extension).
  grid_m: 0.0001                   # cell size of the (rho, z) reachability grid
  samples: [121, 97, 91]           # sweep of outer extension, relative rotation, inner extension
  ray_step_m: 0.00025              # step along each pixel's ray when checking it can be traced
  depth_margin_m: 0.0005           # the ray must stay reachable this far beyond the surface
  min_run_m: 0.001                 # reachable stretches of a ray shorter than this are ignored (edge aliasing)
