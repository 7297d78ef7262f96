"""PR-Net on NYU Depth V2, the paper's settings (sec. 4.1).

304x228 centre crops (after resizing to 320x240), 500 uniformly sampled depth
points for training and testing, D=8 planes with the UR setup (d_1, d_D = min,
max of the sparse input), guided filter, confidence-weighted residual loss.
Adam lr 1e-3, betas (0.9, 0.999), weight decay 1e-6 added to the gradient,
lr x0.2 every 5 epochs, 20 epochs, batch 32 (split over all devices).

    python train.py --config configs/nyu.py --config.data.path /data/nyudepthv2
"""
from prjax.config import base_config


def get_config():
    c = base_config()
    c.data.dataset = "nyu"
    c.data.path = ""                  # required: --config.data.path=/path/to/nyudepthv2
    c.data.height = 228
    c.data.width = 304
    c.data.sparse = "uniform"
    c.data.num_sparse = 500
    c.data.val_size = 0               # all 654 test frames
    c.data.num_workers = 4
    c.model.num_planes = 8
    c.model.plane_setup = "UR"
    c.model.min_depth = 0.1
    c.model.max_depth = 10.0
    # optimiser and schedule: the paper's, as in base_config() (Adam lr 1e-3, betas (0.9, 0.999),
    # weight decay 1e-6, lr x0.2 every 5 epochs, 20 epochs); tests/test_configs.py checks them.
    c.batch_size = 32
    c.log_every_steps = 50
    c.checkpoint_every_steps = 1000
    return c
