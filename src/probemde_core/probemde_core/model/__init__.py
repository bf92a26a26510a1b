"""The depth ensemble: the sparse-conditioned U-Net, checkpoints, calibration, upsampling, the prediction and its sanity figure."""
