# Scene-seed ranges of the dataset splits (half-open [first, last)). They are disjoint, so a
# scene used for training is never used for validation (planner tuning) or for the held-out
# benchmark. `probemde generate --seed S` takes the seeds first+S, first+S+1, ... of each range.
seed_ranges:
  train: [0, 100000]
  val: [100000, 110000]
  test: [200000, 210000]
# Share of --scenes that goes to each split (at least one scene each when --scenes >= 3).
split_fractions:
  train: 0.8
  val: 0.1
  test: 0.1
# Scenes of `make demo` and of the README's example sessions, in this fixed order: the first ten of the test
# range (a block spent long ago, docs/BENCHMARKS.md, so showing them costs no held-out data). `probemde session`
# runs the first unless told otherwise; no scene here was chosen for how it looks.
demo_seeds: [200000, 200001, 200002, 200003, 200004, 200005, 200006, 200007, 200008, 200009]
