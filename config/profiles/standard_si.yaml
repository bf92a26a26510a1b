# An experiment toward a 128x128 ensemble (issue 15), not shipped: the cpu_si network (widths 16-32-64, fully
# convolutional) fine-tuned at twice the resolution from the 64x64 cpu_si members:
#     probemde train --data data/standard --out out/standard_si --profile standard_si --init-from cpu_si --epochs 1
# After one epoch it is worse than the 64x64 default upsampled to 128x128 (docs/BENCHMARKS.md): the same receptive
# field in pixels covers half the image, so a 128x128 profile needs a deeper network or much longer training.
name: standard_si
resolution: [128, 128]
model:
  widths: [16, 32, 64]
  sparse_channels: 16
  convs_per_stage: 1
  sparse_encoding: log            # S = ln(depth / 0.1 mm) at touches, -1 elsewhere (probemde_core.model.sparse)
training:
  members: 3
  epochs: 3                       # fine-tuned from the 64x64 cpu_si members (probemde train --init-from cpu_si)
  batch_size: 16
  lr: 3.0e-4
  precision: auto                 # bf16 autocast where the CPU does bf16 natively (AMX), else fp32 (the shipped
                                  # models were trained on an AMX machine, so in bf16; head and S lift stay float32)
  seed: 0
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
