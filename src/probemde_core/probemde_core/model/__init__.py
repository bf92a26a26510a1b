"""The depth ensemble: the sparse-conditioned U-Net, checkpoints, calibration, upsampling, the prediction and its sanity
figure."""

#: Encoder stages a network may have (unet.DepthUNet): the paper's three, or four (beyond the paper: a network at
#: twice the resolution whose receptive field covers as much of the image as the three-stage one's). Here, not in
#: unet.py, so that the training profiles check it without importing torch.
STAGES = (3, 4)
