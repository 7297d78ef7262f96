"""PR-Net on NYU-sized synthetic indoor scenes (304x228, 500 uniform samples).

The paper's NYU settings (base_config defaults: D=8 UR, Adam 1e-3, wd 1e-6,
lr x0.2 every 5 epochs, 20 epochs, batch 32) on rendered data that needs no
download; useful to check a GPU/TPU setup before the real dataset.
"""
from prjax.config import base_config


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "indoor"
    c.data.height = 228
    c.data.width = 304
    c.data.num_sparse = 500
    c.data.train_size = 2048          # 64 steps per epoch at batch 32
    c.data.val_size = 64
    return c
