# MDE ensemble server (probemde_nodes mde_server).
mde_server:
  ros__parameters:
    weights: ""           # "" = the shipped default ensemble
    device: cpu
    precision: auto       # auto (bf16 where native) | fp32 | bf16 | portable (the same numbers on any x86 CPU;
                          # needs ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE set, as probemde session does)
    output_resolution: model   # depth/variance size: model (the ensemble's grid), camera, or WIDTHxHEIGHT
    first_readers: ""     # nodes whose readers must be matched before the first prediction goes out (probemde
                          # session names its recorder, planner, arm driver and monitor); "" = publish at once
    # each prediction's sanity figure goes out in the status; /diagnostics warns above these limits
    sanity_max_touch_residual: 0.25  # median |ln predicted - ln touched depth| over the touched pixels
    sanity_max_u_ratio: 1.5          # U_total over that of the same image without touches
    # a real camera (docs/USER_GUIDE.md, "A real endoscope camera")
    image_transport: raw   # raw (/camera/image_raw) or compressed (JPEG/PNG on /camera/image_raw/compressed)
    camera_info_file: ""   # camera_info_manager YAML used for every image and published on /camera/camera_info
                           # (the driver must then not publish its own); distortion is undistorted onto K;
                           # "" = read /camera/camera_info
