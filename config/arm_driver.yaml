# Simulated Virtuoso concentric-tube arm driver (probemde_nodes arm_driver): both arms of the system.
arm_driver:
  ros__parameters:
    arm_configs: [arm.yaml, arm_left.yaml]  # one file per arm: dimensions, limits, sensor and safety parameters
    probe_order: travel   # each arm's targets in least-motion order (as the benchmark); 'given': the planner's
    probe_transit: direct  # a partial retraction and one joint-space line between probes where that keeps clear of
                           # the predicted depth (as the benchmark); 'channel': retract into the channel every time
    seed: 0
    trace_samples: 20     # joint-state / capacitance samples published per probe
