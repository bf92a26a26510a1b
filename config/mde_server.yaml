# MDE ensemble server (probemde_nodes mde_server).
mde_server:
  ros__parameters:
    weights: ""           # "" = the shipped default ensemble
    device: cpu
    output_resolution: model   # depth/variance size: model (the ensemble's grid), camera, or WIDTHxHEIGHT
