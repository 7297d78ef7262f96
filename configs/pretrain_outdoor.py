"""The shipped outdoor model (``pretrained/outdoor``): PR-Net for spinning-LiDAR input, trained on the synthetic
street world of prjax/data/street.py and the real PandaSet training frames of ../shared/realdata, mixed in every
epoch.

    python train.py --config configs/pretrain_outdoor.py        # -> runs/pretrain_outdoor (resumable)

(``bash pretrained/recipe_outdoor.sh`` runs it and ships the result.) What it is, and why
(pretrained/RESEARCH.md, "Outdoor"):

* the data: 128x256 windows of street frames seen by KITTI's and PandaSet's rigs (camera and LiDAR: the
  LiDAR's own viewpoint, so far points show through near edges; no returns from the sky, few from glass and
  dark paint, fewer far away; the HDL-64E and Pandar64 beam layouts; depths to 80 m), with camera effects and
  the RGB blanked in 20 % of them; and 128x256 windows of PandaSet frames 00000-00020 at their native
  960x540 (the spinning LiDAR's ``sparse/`` as input, the forward LiDAR's ``gt/`` as target), 30 % of every
  epoch. Frames 00021-00027 are never trained on: they are the PandaSet validation split;
* the network: D = 16 UR planes (a CPU budget: the paper's D = 64 costs 2.6x the step time at this size),
  depth range 0.1-90 m, the linear prior (``model.prior_fill="linear"``) as a fourth input with
  ``prior_skip`` and ``prior_gate`` (depth = prior + g (PR read-out - prior)), the residual trained where
  half a plane step can fix the depth (``loss.residual_from_depth="reachable"``), as the indoor model;
* at inference: native resolution (the windows are crops of full-resolution frames, so objects are as
  large in pixels as in the user's frames).
"""
import pathlib

from prjax.config import base_config

PANDASET = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "pandaset"
PANDASET_TRAIN = ("00000-00020",)
PANDASET_VAL = ("00021-00027",)


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "outdoor"
    c.data.street_cameras = ("kitti", "pandaset")
    c.data.height = 128
    c.data.width = 256
    c.data.sparse = "lidar"
    c.data.appearance_aug = True
    c.data.rgb_dropout = 0.2
    c.data.mix_path = str(PANDASET)
    c.data.mix_frames = PANDASET_TRAIN
    c.data.mix_fraction = 0.3
    c.data.mix_depth_scale = 1000.0
    c.data.num_workers = 2
    c.data.prefetch = 4
    c.batch_size = 8
    c.data.train_size = 560                    # street windows per epoch, + 240 PandaSet windows: 100 steps
    c.num_epochs = 10                          # 1000 steps, lr x0.2 every 4 epochs
    c.optim.decay_every_epochs = 4
    c.data.val_size = 16
    c.eval_every_epochs = 2
    c.num_val_pictures = 2
    c.log_every_steps = 20
    c.checkpoint_every_steps = 50              # resumable: at most 50 steps are lost to a kill -9
    c.keep_checkpoints = 2
    c.progress_bar = True
    c.eval_max_depth = 0.0

    c.model.num_planes = 16
    c.model.min_depth = 0.1
    c.model.max_depth = 90.0
    c.model.prior = "pyramid"
    c.model.prior_skip = True
    c.model.prior_gate = True
    c.model.prior_fill = "linear"
    c.loss.residual_from_depth = "reachable"
    return c
