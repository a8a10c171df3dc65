# The dev-train run behind the default weights, continued with synthetic rooms mixed in at full
# rotation: real redkitchen 0-29 (3DMatch + 3DLoMatch pairs, crop pairs) plus generated pairs
# of other rooms, so the descriptor sees more than one scene. Generate the synthetic part first:
#   lahnet synth --out data/synth-mix --pairs 240 --seed 11
#   lahnet synth --out data/synth-mix --pairs 80 --seed 12 --overlap 0.1-0.3 --benchmark 3DLoMatch
#   lahnet train --config dev-mix --out RUN_DIR   (from the repository root)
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
out: runs/dev-mix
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
seed: 2
checkpoint_every: 20
