# The paper's ensemble recipe at the cpu profile's size: K = 3 members trained with the scale-invariant loss
# only, U = their spread (no variance heads, no variance scale). The shipped default until 2026-12-16; kept
# for the reproduction of the paper's Table I at 64x64 (weights in probemde_core/weights/cpu_si,
# docs/MODEL_CARD.md).
name: cpu_si
resolution: [64, 64]
model:
  widths: [16, 32, 64]
  sparse_channels: 16
  convs_per_stage: 1
  sparse_encoding: log            # S = ln(depth / 0.1 mm) at touches, -1 elsewhere (probemde_core.model.sparse)
training:
  members: 3
  epochs: 6                       # the shipped default was trained with 6 (docs/MODEL_CARD.md)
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
dataset:                          # probemde generate --scenes 500 --views 4 --resolution 64
  scenes: 500                     # -> 1600 train / 200 val / 200 test frames (80/10/10 by scene)
  views: 4
