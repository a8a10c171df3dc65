# Continue the dev-train run behind the default weights with the 3DLoMatch (10-30 % overlap)
# dev-train pairs added to the 3DMatch ones and lower-overlap crop pairs; lower learning rate.
#   lahnet train --config dev-continue --out RUN_DIR   (from the repository root)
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
out: runs/dev-continue
epochs: 40
batch_size: 4
optimizer: adam
lr: 2.0e-4
momentum: 0.9
weight_decay: 0.0
gamma: 0.97
voxel_size: 0.05
rotation_deg: 180
safe_radius: 0.1
workers: 1
seed: 1
checkpoint_every: 20
