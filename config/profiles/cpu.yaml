# CPU profile: sized (by measurement, see docs/BENCHMARKS.md) so that the whole training - 3 members
# plus the RGB-only model - takes about an hour on 2 CPU cores, and still gives a clearly useful
# model (25 random touches cut AbsRel well below the 0-touch value).
name: cpu
resolution: [64, 64]
model:
  widths: [16, 32, 64]
  sparse_channels: 16
  convs_per_stage: 1
  sparse_encoding: log            # S = ln(depth / 0.1 mm) at touches, -1 elsewhere (probemde_core.model.sparse)
  heteroscedastic: true           # beyond the paper: each member also predicts the variance of ln depth
                                  # (Gaussian NLL on the detached mean); U = mean aleatoric + ensemble variance
  variance_head: context          # that head also sees the coarser decoder stages and where the touches are
                                  # (unet.DepthUNet; 'local': the last features only, the first shipped form)
training:
  members: 3
  epochs: 6                       # the shipped default was trained with 6 (docs/MODEL_CARD.md)
  batch_size: 16
  lr: 3.0e-4
  precision: auto                 # bf16 autocast where the CPU does bf16 natively (AMX), else fp32 (the shipped
                                  # models were trained on an AMX machine, so in bf16; head and S lift stay float32)
  seed: 0
  calibrate_variance: true        # fit one scale of U on the val split after training (probemde_core.model.calibration)
  sparse_sets_per_image: 10
  empty_sets: 1
  val_sparse_sets_per_image: 4
  sparse_density:
    random_points: [1, 100]
    cluster_count: [1, 4]
    cluster_points: [2, 20]
    cluster_sigma_frac: [0.02, 0.08]
    pixel_probability: [5.0e-4, 2.0e-2]
  depth_stretch:                  # the paper's real-data remedy: scale a sample's depth map (GT and
    probability: 0.5              # touches) by a random factor the image cannot show, so the model
    range: [0.6, 1.6]             # takes scale from S; never applied to sets without touches
dataset:                          # probemde generate --scenes 500 --views 4 --resolution 64
  scenes: 500                     # -> 1600 train / 200 val / 200 test frames (80/10/10 by scene)
  views: 4
