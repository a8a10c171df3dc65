# LAHNet on synthetic 3DMatch-like data written by `lahnet synth` (indoor, 2.5 cm voxels).
#   lahnet synth --out data/synth-train --pairs 2000 --seed 1
#   lahnet synth --out data/synth-val --pairs 100 --seed 2
#   lahnet train --config synthetic-3dmatch
data: [data/synth-train]
val: data/synth-val
val_pairs: 50
out: runs/synthetic-3dmatch
epochs: 100
batch_size: 4
lr: 0.1
momentum: 0.8
weight_decay: 1.0e-4
gamma: 0.99
voxel_size: 0.025
rotation_deg: 180
workers: 2
seed: 0
model: {}   # the paper's settings; FCGF: {group_transformer: false, interaction_transformer: false}
