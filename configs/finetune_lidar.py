"""Fine-tune the shipped outdoor model on your own LiDAR rig from camera frames and scans alone (no ground truth).

    python train.py --config configs/finetune_lidar.py              # -> runs/finetune_lidar (resumable)

As given, it fine-tunes ``pretrained/outdoor`` on the PandaSet training frames of ../shared/realdata
(00000-00020) from their spinning LiDAR's ``sparse/`` alone: every training sample is a 128x256 window of a
frame resized by a factor of 0.5-1.5 (``data.zoom_range``: the scan's points kept, so it gets denser or
sparser, as other rigs' scans are), whose points are split, anew for every (frame, epoch), into the input
(80 %) and the target (the held-out 20 %, ``data.holdout_fraction``); the loss counts only the held-out
points. The folder's ``gt/`` (a second LiDAR) is not trained on; it scores the validation frames 00021-00027,
whole (``data.val_whole_frames``: the frames and numbers evaluate.py gives, so ``best/`` is chosen on them).

What held-out points cannot teach: they lie on the input's own scan lines, so the network is never scored
between the lines or where the LiDAR never reaches, and a scan's own errors (points that show through near
edges from the LiDAR's viewpoint) are targets too (docs/finetuning.md, "Learning from scans alone").

Your own rig: a folder with ``rgb/`` (or ``image/``), ``sparse/`` (16-bit PNGs or .npy metres; the scans
projected into the camera) and, optionally, ``K.txt``:

    python train.py --config configs/finetune_lidar.py --config.data.path=/data/myrig \\
        --config.data.depth_scale=256 --config.data.train_frames=0000-0899 --config.data.val_frames=1000-1099 \\
        --workdir runs/myrig

Without a ``gt/`` its validation frames are scored on held-out points too (``--holdout``'s protocol).
"""
import pathlib

from prjax.config import base_config

PANDASET = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "pandaset"


def get_config():
    c = base_config()
    c.init_from = "pretrained/outdoor"         # parameters + BatchNorm statistics; fresh Adam and schedule
    # the shipped model's network (init_from checks that every model field agrees)
    c.model.num_planes = 16
    c.model.min_depth = 0.1
    c.model.max_depth = 90.0
    c.model.prior = "pyramid"
    c.model.prior_skip = True
    c.model.prior_gate = True
    c.model.prior_fill = "linear"
    c.loss.residual_from_depth = "reachable"

    c.data.dataset = "folder"
    c.data.path = str(PANDASET)
    c.data.depth_scale = 1000.0                # millimetre PNGs
    c.data.train_frames = ("00000-00020",)
    c.data.val_frames = ("00021-00027",)
    c.data.sparse = "given"                    # the scans in sparse/
    c.data.holdout_fraction = 0.2              # the target: 20 % of each window's points, held out of its input
    c.data.height = 128                        # random training windows of the (zoomed) frames
    c.data.width = 256
    c.data.zoom_range = (0.5, 1.5)             # each frame resized by 0.5-1.5 first, every point kept: scans up to
                                               # 4x denser or 2.25x sparser than the rig's (RESEARCH.md O12-O13)
    c.data.num_workers = 2
    c.data.prefetch = 4
    c.data.val_size = 0
    c.data.val_whole_frames = True             # validate on the whole frames, as evaluate.py scores them (centre
                                               # 128x256 windows ranked runs wrongly: RESEARCH.md O31)

    c.batch_size = 8
    c.data.train_size = 0
    c.num_epochs = 150                         # 21 frames: 2 steps per epoch, 300 steps (about 28 minutes; the
                                               # shipped model ran 225 epochs, 450 steps: RESEARCH.md O14)
    c.optim.lr = 2e-4
    c.optim.decay_every_epochs = 100
    c.eval_every_epochs = 50
    c.num_val_pictures = 2
    c.log_every_steps = 10
    c.checkpoint_every_steps = 20
    c.keep_checkpoints = 2
    c.eval_max_depth = 0.0
    return c
