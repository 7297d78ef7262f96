"""Fine-tune the shipped indoor model on the real HoloLens RGB-D sequence of ../shared/realdata.

    python train.py --config configs/finetune_hololens.py          # -> runs/finetune_hololens (resumable)

The frames (``../shared/realdata/hololens``, MANIFEST.md): 540x360 RGB and a registered depth map
in millimetre PNGs with stripe-shaped holes, one K.txt; no sparse input, so the points are drawn
from the depth map for every frame and epoch. The split is the manifest's, by name: train
00003-00284, validation 00305-00378 (the frames between are left out, so no validation frame is a
neighbour of a training frame). Holes are no measurement: no point is drawn there and no loss or
metric counts them.

Your own sensor: a folder with ``rgb/`` (or ``image/``) and ``gt/`` depth PNGs (or .npy metres) and a
``K.txt``; point this config at it and name your split (docs/finetuning.md, "An RGB-D sensor"):

    python train.py --config configs/finetune_hololens.py --config.data.path=/data/mysensor \\
        --config.data.train_frames=0000-0899 --config.data.val_frames=1000-1099 --workdir runs/mysensor
"""
import pathlib

from prjax.config import base_config

HOLOLENS = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "hololens"


def get_config():
    c = base_config()
    c.init_from = "pretrained/indoor"          # parameters + BatchNorm statistics; fresh Adam and schedule
    # the shipped model's network (init_from checks that every model field agrees)
    c.model.prior = "pyramid"
    c.model.prior_skip = True
    c.model.prior_fill = "linear"              # train on the linear prior that the shipped model runs on
    c.loss.residual_from_depth = "reachable"
    c.model.prior_gate = True                  # depth = prior + g (PR read-out - prior), g learned per pixel (a new
                                               # part: it starts at g = 1/2; pretrained/RESEARCH.md, finding 11)

    c.data.dataset = "folder"
    c.data.path = str(HOLOLENS)
    c.data.depth_scale = 1000.0                # millimetre PNGs
    c.data.train_frames = ("00003-00284",)
    c.data.val_frames = ("00305-00378",)
    c.data.resize_long_side = 256              # the working size; the run saves model.inference_max_side = 256
    c.data.height = 128                        # random training windows of the 256x172 frames
    c.data.width = 160
    c.data.sparse = "uniform"                  # drawn from gt/ (there is no sparse/)
    c.data.num_sparse = 232                    # validation windows: 500 points of 540x360 at 256x172 (1.1 %)
    c.data.sparse_density_range = (0.005, 0.025)  # training: 0.5-2.5 % of the working-size pixels (about 220
    c.data.sparse_patterns = ("uniform", "scanlines")                # to 1100 points of a full frame)
    c.data.num_workers = 2
    c.data.prefetch = 4
    c.data.val_size = 24

    c.batch_size = 8
    c.num_epochs = 15                          # 35 steps per epoch (280 frames, batch 8): 525 steps, 25 min
    c.optim.lr = 5e-4
    c.optim.decay_every_epochs = 7             # lr x0.2 after epochs 7 and 14
    c.eval_every_epochs = 5
    c.num_val_pictures = 2
    c.log_every_steps = 10
    c.checkpoint_every_steps = 50
    c.keep_checkpoints = 2
    return c
