"""Default config: the full PR-Net on small embedded synthetic indoor scenes.

A few minutes on an idle two-core CPU (~7 CPU-minutes in all, 200 steps):
64x96 images, batch 4, D=8, UR planes, guided filter and confidence-weighted
residual loss on -- exactly the paper's network and loss; only the data size
and the number of steps shrink. The optimiser is
the paper's Adam (1e-3, wd 1e-6) with lr x0.2 every 5 epochs over 20 short
epochs.

    python train.py                                   # this config
    python train.py --config.max_steps=40             # smoke run
"""
from prjax.config import base_config


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "indoor"
    c.data.height = 64
    c.data.width = 96
    c.data.num_sparse = 100           # 1.6% of the pixels (NYU: 500 of 304x228 = 0.7%)
    c.data.train_size = 40            # 10 steps per epoch at batch 4
    c.data.val_size = 16
    c.batch_size = 4
    c.num_epochs = 20                 # 200 steps
    c.log_every_steps = 5
    c.checkpoint_every_steps = 50
    c.keep_checkpoints = 2
    c.eval_every_epochs = 2
    c.num_val_pictures = 4
    return c
