# MDE ensemble server (probemde_nodes mde_server).
mde_server:
  ros__parameters:
    weights: ""           # "" = the shipped default ensemble
    device: cpu
