# CPU profile: sized (by measurement, see docs/BENCHMARKS.md) so that the whole training - 3 members
# plus the RGB-only model - takes about an hour on 2 CPU cores, and still gives a clearly useful
# model (25 random touches cut AbsRel well below the 0-touch value).
name: cpu
resolution: [64, 64]
model:
  widths: [16, 32, 64]
  sparse_channels: 16
training:
  members: 3
  epochs: 12
  batch_size: 16
  lr: 3.0e-4
  precision: bf16                 # AMX bf16 autocast: ~2-4x faster training on these CPUs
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
dataset:
  scenes: 500
  views: 4
