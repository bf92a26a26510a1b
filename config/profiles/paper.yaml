# The paper's setting (Fig. 2, "Ensemble Training"): 512x512, encoder 64-128-256 channels reaching
# 64x64x256, K = 3 members, 50 epochs, Adam lr 3e-4, 10 sparse sets per image. Meant for a GPU
# (`probemde train --profile paper --device cuda`, or torchrun for several GPUs).
name: paper
resolution: [512, 512]            # width, height (multiples of 8)
model:
  widths: [64, 128, 256]          # channels of the 3 encoder stages (H, H/2, H/4 -> pooled to H/8)
  sparse_channels: 16             # S lifted to 16 channels by a 2-D conv (paper)
  convs_per_stage: 1              # conv + ReLU per encoder/decoder stage (paper: 1)
  sparse_encoding: log            # S = ln(depth / 0.1 mm) at touches, -1 elsewhere (probemde_core.model.sparse)
training:
  members: 3                      # K
  epochs: 50
  batch_size: 8                   # global batch (split across torchrun ranks)
  lr: 3.0e-4
  precision: fp32                 # autocast during training: auto (bf16 where native), fp32 or bf16
  seed: 0                         # member k: seed + k; RGB-only: seed + 1000
  sparse_sets_per_image: 10
  empty_sets: 1                   # of the 10, how many have no touched point
  val_sparse_sets_per_image: 4
  sparse_density:                 # log-uniform ranges; strategies take turns over the non-empty sets
    random_points: [1, 500]       # random: k points
    cluster_count: [1, 5]         # cluster based: number of Gaussian clusters
    cluster_points: [3, 60]       # ... points drawn per cluster
    cluster_sigma_frac: [0.01, 0.06]   # ... cluster std as a fraction of the image size
    pixel_probability: [1.0e-4, 5.0e-3]  # pixel likelihood: per-pixel probability
  depth_stretch:                  # scale GT + touches of a sample together (0 = off)
    probability: 0.5
    range: [0.6, 1.6]
dataset:                          # what `probemde generate` should make for this profile
  scenes: 2500
  views: 4
