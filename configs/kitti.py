"""PR-Net on the KITTI Depth Completion benchmark, the paper's settings (sec. 4.1).

1216x256 bottom crops, the given LiDAR projection as sparse input, D=64 planes
with the UR setup, depth range up to ~90 m, guided filter and confidence on.
Adam lr 1e-3, betas (0.9, 0.999), weight decay 1e-6, lr x0.2 every 5 epochs,
20 epochs, batch 8 (split over all devices); validation on the official
1000-frame selected validation set.

    python train.py --config configs/kitti.py --config.data.path /data/kitti
"""
from prjax.config import base_config


def get_config():
    c = base_config()
    c.data.dataset = "kitti"
    c.data.path = ""                  # required: --config.data.path=/path/to/kitti
    c.data.height = 256
    c.data.width = 1216
    c.data.sparse = "given"
    c.data.val_size = 0               # all 1000 selected validation frames
    c.data.num_workers = 4
    c.model.num_planes = 64
    c.model.plane_setup = "UR"
    c.model.min_depth = 0.1
    c.model.max_depth = 90.0
    # optimiser and schedule: the paper's, as in base_config() (Adam lr 1e-3, betas (0.9, 0.999),
    # weight decay 1e-6, lr x0.2 every 5 epochs, 20 epochs); tests/test_configs.py checks them.
    c.batch_size = 8
    c.log_every_steps = 50
    c.checkpoint_every_steps = 2000
    return c
