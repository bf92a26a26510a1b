# Simulated endoscope camera (probemde_nodes scene_publisher).
scene_publisher:
  ros__parameters:
    seed: 200000          # scene seed; 200000-209999 are held-out test scenes (config/dataset.yaml)
    view: 0
    width: 128            # the grid of the shipped 128x128 ensembles (`standard`, `standard_noise`); other sizes
                          # are resized by the MDE server (`probemde session` sets the ensemble's own grid)
    height: 128
    fov_deg: 85.0
    rate_hz: 4.0          # a static scene re-streamed like a live camera
    camera_speed_m_s: 0.0   # > 0: the camera moves along the lumen (out and back), a new frame every tick
    camera_renderer: mesh   # a moving camera's frames: mesh (the scene's surface ray-cast) or trace (sphere tracer)
    compressed_format: ""  # also publish /camera/image_raw/compressed: png or jpeg ("" = raw images only)
    jpeg_quality: 90
    publish_camera_info: true   # false when the MDE server publishes a camera_info_file's
