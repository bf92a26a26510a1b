# Simulated Virtuoso concentric-tube arm driver (probemde_nodes arm_driver).
arm_driver:
  ros__parameters:
    arm_config: arm.yaml  # dimensions, limits, sensor and safety parameters (config/arm.yaml)
    seed: 0
    trace_samples: 20     # joint-state / capacitance samples published per probe
