# Simulated Virtuoso concentric-tube arm driver (probemde_nodes arm_driver): both arms of the system.
arm_driver:
  ros__parameters:
    arm_configs: [arm.yaml, arm_left.yaml]  # one file per arm: dimensions, limits, sensor and safety parameters
    probe_order: travel   # each arm's targets in least-motion order (as the benchmark); 'given': the planner's
    probe_transit: direct  # a partial retraction and one joint-space line between probes where that keeps clear of
                           # the predicted depth (as the benchmark); 'channel': retract into the channel every time
    seed: 0
    trace_samples: 20     # joint-state / capacitance samples published per probe
    joint_state_rate_hz: 10.0  # /arm/joint_states with every joint of all arms this often, probing or not (0: off)
    max_targets_per_batch: 64  # a larger batch is refused whole (the planner sends per_iteration, or
                               # exhaustive_batch in exhaustive mode, at a time)
    # a predicted map is the tissue the tube bodies are checked against only if it passes these checks; an
    # invalid or missing map refuses the batch (no probing, targets counted as 'refused')
    map_min_valid_share: 0.9   # share of its pixels with a finite, positive depth
    map_min_depth_m: 0.001     # plausible depths [m]
    map_max_depth_m: 0.5
    map_max_age_s: 30.0        # its stamp at most this far from the targets'; targets wait at most this long for
                               # the prediction they were planned from
    map_max_touch_residual: 0.25  # the MDE server's sanity figure of the map, where its status gives one: median
                                  # |ln predicted - ln touched depth| over the touched pixels
    map_max_u_ratio: 1.5          # its U_total over that of the same image without touches
