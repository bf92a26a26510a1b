# MDE ensemble server (probemde_nodes mde_server).
mde_server:
  ros__parameters:
    weights: ""           # "" = the shipped default ensemble
    device: cpu
    output_resolution: model   # depth/variance size: model (the ensemble's grid), camera, or WIDTHxHEIGHT
    first_readers: ""     # nodes whose readers must be matched before the first prediction goes out (probemde
                          # session names its recorder, planner, arm driver and monitor); "" = publish at once
