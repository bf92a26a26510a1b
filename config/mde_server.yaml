# MDE ensemble server (probemde_nodes mde_server).
mde_server:
  ros__parameters:
    weights: ""           # "" = the shipped default ensemble
    device: cpu
    output_resolution: model   # depth/variance size: model (the ensemble's grid), camera, or WIDTHxHEIGHT
    first_readers: ""     # nodes whose readers must be matched before the first prediction goes out (probemde
                          # session names its recorder, planner, arm driver and monitor); "" = publish at once
    # each prediction's sanity figure goes out in the status; /diagnostics warns above these limits
    sanity_max_touch_residual: 0.25  # median |ln predicted - ln touched depth| over the touched pixels
    sanity_max_u_ratio: 1.5          # U_total over that of the same image without touches
