# The published FCGF width (32-256 channels, twice the default weights' 16-128) from scratch
# on the dev-train items of dev-continue: 3DMatch + 3DLoMatch pairs of fragments 0-29 and crop
# pairs of their scans, full rotation, Adam 1e-3. Asks whether capacity limits the default.
#   lahnet train --config dev-wide --out RUN_DIR   (from the repository root)
data: [../shared/data/real/3dmatch-dev]
benchmarks_dir: ../shared/data/real/benchmarks
benchmark: 3DMatch
train_benchmarks: [3DMatch, 3DLoMatch]
split: dev-train
self_supervised: [../shared/data/real/3dmatch-dev/7-scenes-redkitchen]
self_supervised_overlap: [0.15, 0.7]
init_weights: null
val: ../shared/data/real/3dmatch-dev
val_split: dev-val
val_pairs: 104
select: rr
out: runs/dev-wide
epochs: 40
batch_size: 4
optimizer: adam
lr: 1.0e-3
momentum: 0.9
weight_decay: 0.0
gamma: 0.97
voxel_size: 0.05
rotation_deg: 180
safe_radius: 0.1
workers: 1
seed: 3
checkpoint_every: 40
model:
  group_transformer: false
  interaction_transformer: false
  channels: [32, 64, 128, 256]
  tr_channels: [64, 64, 64, 128]
