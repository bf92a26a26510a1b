# Standard profile (issue 15, beyond the paper): 128x128 with a fourth encoder stage, so the receptive field covers
# the same share of the image as the 64x64 `cpu` network's (a three-stage network at 128x128, fine-tuned from the
# 64x64 members, was worse than upsampling them: docs/BENCHMARKS.md). The cpu recipe otherwise. On one core of a
# 2-core AMD EPYC, ~1000 s per epoch and model (6 epochs x 3 members + the RGB-only model: ~6.7 h), so it trains
# in the background, resumably (re-run the same command), or one process per core with --models (then once without):
#     probemde generate --out data/standard --scenes 500 --views 4 --resolution 128
#     probemde train --data data/standard --out out/standard --profile standard --threads 1
#     (two cores: add --models member_0,member_1 on one and --models member_2,rgb_only on the other)
# The shipped `standard` ensemble was then fine-tuned with --dense-clusters 0.25 (dense clusters of touches, issue 37;
# docs/MODEL_CARD.md); training from scratch, add --dense-clusters to get such sets from the start.
name: standard
resolution: [128, 128]
model:
  widths: [16, 32, 64, 128]       # four stages: 128 -> 8x8 at the bottom, as the cpu network's 64 -> 8
  sparse_channels: 16
  convs_per_stage: 1
  sparse_encoding: log            # S = ln(depth / 0.1 mm) at touches, -1 elsewhere (probemde_core.model.sparse)
  heteroscedastic: true           # beyond the paper: each member also predicts the variance of ln depth
                                  # (Gaussian NLL on the detached mean); U = mean aleatoric + ensemble variance
  variance_head: context          # that head also sees the coarser decoder stages and where the touches are
                                  # (unet.DepthUNet; 'local': the last features only, the first shipped form)
training:
  members: 3
  epochs: 6                       # as the cpu profile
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
dataset:                          # probemde generate --scenes 500 --views 4 --resolution 128
  scenes: 500                     # -> 1600 train / 200 val / 200 test frames (80/10/10 by scene)
  views: 4
