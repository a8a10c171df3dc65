# LAHNet on the real 3DMatch training set in FCGF's layout (threedmatch/*.npz + *-0.30.txt).
data: [data/threedmatch]
data_format: fcgf
val: data/3dmatch-val        # a 3DMatch-layout benchmark of the validation scenes
out: runs/3dmatch
epochs: 100
batch_size: 4
voxel_size: 0.025
rotation_deg: 180
workers: 4
model: {conv1_kernel: 7}
