"""PR-Net on KITTI-like synthetic outdoor scenes with LiDAR-pattern sparse input.

KITTI's model settings (D=64, UR planes, max depth 90 m) on 1216x256 rendered
frames with a simulated scan-line sparse pattern; batch 8 as in the paper.
"""
from prjax.config import base_config


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "outdoor"
    c.data.height = 256
    c.data.width = 1216
    c.data.sparse = "lidar"
    c.data.train_size = 1024
    c.data.val_size = 32
    c.model.num_planes = 64
    c.model.min_depth = 0.1
    c.model.max_depth = 90.0
    c.batch_size = 8
    c.eval_max_depth = 0.0
    c.checkpoint_every_steps = 1000
    return c
