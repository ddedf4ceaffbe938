"""Batch and observation keys shared by the dataset, the policy and the environments."""

QPOS = "qpos"
IMAGES = "images"
ACTIONS = "actions"
IS_PAD = "is_pad"
IMU = "imu"

# ImageNet statistics: ACT normalises its (pre-trained) ResNet18 inputs with them.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# ACT clips the per-dimension standard deviation of qpos and actions at this value.
STD_CLIP = 1e-2
