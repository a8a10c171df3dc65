# LAHNet on KITTI odometry (FCGF: 0.3 m voxels, conv1 kernel 5, batch 8, 200 epochs, no
# rotation augmentation in practice). Pairs and ICP-refined ground truth come from
# lahnet_rs.data.KITTIOdometry (sequences 0-5 train, 6-7 validation).
data: [data/kitti]
data_format: kitti
kitti_train: [0, 1, 2, 3, 4, 5]
out: runs/kitti
epochs: 200
batch_size: 8
voxel_size: 0.3
rotation_deg: 0
workers: 4
model: {conv1_kernel: 5}
