# Fine-tune the bundled weights (synthetic indoor, 5 cm) on the real dev scene's dev-train
# split (redkitchen fragments 0-29; labelled 3DMatch pairs + crop pairs of the same scans),
# full rotation augmentation, validated on dev-val (fragments 30-59), best epoch by dev-val RR.
#   lahnet train --config dev-finetune --out RUN_DIR   (from the repository root)
data: [../shared/data/real/3dmatch-dev]
benchmarks_dir: ../shared/data/real/benchmarks
split: dev-train
self_supervised: [../shared/data/real/3dmatch-dev/7-scenes-redkitchen]
init_weights: default
val: ../shared/data/real/3dmatch-dev
val_split: dev-val
val_pairs: 104
select: rr
out: runs/dev-finetune
epochs: 30
batch_size: 4
optimizer: adam
lr: 3.0e-4
momentum: 0.9
weight_decay: 0.0
gamma: 0.95
voxel_size: 0.05
rotation_deg: 180
safe_radius: 0.1
workers: 1
seed: 0
checkpoint_every: 20
