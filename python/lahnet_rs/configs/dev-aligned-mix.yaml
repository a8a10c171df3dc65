# The default weights (since 2026-12-18, eighth session): the previous default (dev-aligned,
# 21 + 16 epochs) continued in the aligned regime with synthetic rooms mixed into the real
# dev-train items, so the descriptor sees rooms other than the redkitchen. Generate the
# synthetic part first (the same rooms as dev-mix.yaml):
#   lahnet synth --out data/synth-mix --pairs 240 --seed 11
#   lahnet synth --out data/synth-mix --pairs 80 --seed 12 --overlap 0.1-0.3 --benchmark 3DLoMatch
#   lahnet train --config dev-aligned-mix --out RUN_DIR   (from the repository root)
# The split filters the dev scene only; synthetic folders use their own ground truth.
data: [../shared/data/real/3dmatch-dev, data/synth-mix]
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
out: runs/dev-aligned-mix
epochs: 10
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
