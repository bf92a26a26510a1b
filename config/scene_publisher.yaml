# Simulated endoscope camera (probemde_nodes scene_publisher).
scene_publisher:
  ros__parameters:
    seed: 200000          # scene seed; 200000-209999 are held-out test scenes (config/dataset.yaml)
    view: 0
    width: 64             # the resolution of noise_aware, the ensemble the session reads arm touches with; other
                          # sizes are resized by the MDE server (the exact-touch default, `standard`, is 128x128)
    height: 64
    fov_deg: 85.0
    rate_hz: 4.0          # a static scene re-streamed like a live camera
