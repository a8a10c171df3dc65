# The default weights continued on pairs in one orientation: each dev-train source is first
# turned by its ground-truth rotation, then both clouds get their own rotation of up to 15°,
# which is what the descriptor sees after the test-time rotation search (<= 15° yaw left)
# and a re-orientation (a few degrees left). Validation turns its sources the same way.
#   lahnet train --config dev-aligned --out RUN_DIR   (from the repository root)
data: [../shared/data/real/3dmatch-dev]
benchmarks_dir: ../shared/data/real/benchmarks
benchmark: 3DMatch
train_benchmarks: [3DMatch, 3DLoMatch]
split: dev-train
self_supervised: [../shared/data/real/3dmatch-dev/7-scenes-redkitchen]
self_supervised_overlap: [0.15, 0.7]
init_weights: default
val: ../shared/data/real/3dmatch-dev
val_split: dev-val
val_pairs: 104
select: rr
out: runs/dev-aligned
epochs: 30
batch_size: 4
optimizer: adam
lr: 2.0e-4
momentum: 0.9
weight_decay: 0.0
gamma: 0.97
voxel_size: 0.05
rotation_deg: 15
pair_orientation: aligned
safe_radius: 0.1
workers: 1
seed: 3
checkpoint_every: 20
