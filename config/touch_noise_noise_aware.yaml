# The fit the shipped `noise_aware` ensemble was trained on (`probemde train --touch-noise
# touch_noise_noise_aware.yaml`, docs/MODEL_CARD.md), kept for that: raw touches of one arm, before the sensor's
# depth offset existed (its bias is the raw touches' median error). config/touch_noise.yaml is the current fit
# (after the offset); `probemde calibrate` no longer measures this one (one arm, no body check, no standoff).
# Touch noise of the simulated arm, measured (not chosen): the error of a contact's depth against the
# ground truth at the pixel it re-projects to. `probemde train` adds noise drawn from it to the
# touched depths of training sparse sets (profile key training.touch_noise; docs/MODEL_CARD.md).
# Written by: python -m bench.touch_noise --scenes 20 --probes 15 --resolution 64 --write config/touch_noise.yaml
# on 2026-12-16, x86_64 CPU, from 280 contacts of 300 probes on training scenes 0-19 (one arm, probes in the planner order).
# That calibration tool has since become `probemde calibrate`; the file was config/touch_noise.yaml then.
bias_m: 0.0005434            # median error (the tissue's indentation shows as depth)
std_m: 0.0003686             # robust spread (1.4826 MAD): calibration, curvature, encoders
slip_probability: 0.0607     # share of errors beyond 4 spreads (occlusion edges)
slip_std_m: 0.0058551        # their spread around the bias
