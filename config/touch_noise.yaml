# Touch noise of the simulated arm, measured (not chosen): the error of a contact's depth against the
# ground truth at the pixel it re-projects to, after the sensor's depth offset (0.410 mm, config/arm.yaml).
# `probemde train` adds noise drawn from it to the touched depths of training sparse sets
# (profile key training.touch_noise; docs/MODEL_CARD.md).
# Written by: probemde calibrate --scenes 20 --probes 15 --resolution 64 --write config/touch_noise.yaml
# on 2026-12-20, x86_64 CPU, from 265 contacts of 300 probes on training scenes (every arm, body check and standoff).
bias_m: -0.0000036            # median error left after the offset
std_m: 0.0002314             # robust spread (1.4826 MAD): calibration, curvature, encoders
slip_probability: 0.0302     # share of errors beyond 4 spreads (occlusion edges)
slip_std_m: 0.0014555        # their spread around the bias
