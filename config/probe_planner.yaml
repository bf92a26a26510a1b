# SVGD probe planner (probemde_nodes probe_planner).
probe_planner:
  ros__parameters:
    strategy: probemde    # random | spaced_random | farthest_point | greedy_variance | stein_variance |
                          # greedy_gradient | probemde | lookahead (beyond the paper)
    per_iteration: 5      # the paper: 5 probes per iteration ...
    iterations: 5         # ... for 5 iterations
    epsilon: 0.0          # stop once U_total <= epsilon [m^2]; 0 = budget only
    retries: 0            # re-plan targets that gave no contact, up to N times per iteration (0: the paper)
    seed: 0
    reachable_only: true  # choose only pixels an arm can reach (predicted depth + the arms' workspaces)
    arm_configs: [arm.yaml, arm_left.yaml]  # the arms (config/arm.yaml: right, config/arm_left.yaml: left)
    exhaustive: 0         # > 0: no planning; probe a grid of about N reachable points (paper, Physical Experiments)
    exhaustive_batch: 25  # exhaustive mode: targets sent per batch (each batch waits for its measurements)
    weights: ""           # lookahead only: its ensemble ("" = the shipped default; the session passes the server's)
    device: cpu
    precision: auto       # auto (bf16 where native) | fp32 | bf16 | portable (the same numbers on any x86 CPU;
                          # needs ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE set, as probemde session does)
