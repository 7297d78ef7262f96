"""The shipped indoor model's second stage (``pretrained/indoor``, MODEL.md): the synthetic-trained network of
configs/pretrain_indoor.py trained further on the synthetic world and the real HoloLens frames of
../shared/realdata, mixed in every epoch, with a learned blend with its linear prior (``model.prior_gate``).

    python train.py --config configs/pretrain_indoor.py            # stage 1 -> runs/pretrain_indoor
    python train.py --config configs/indoor_real.py                # stage 2 -> runs/indoor_real (resumable)

(``bash pretrained/recipe_indoor.sh`` runs both and ships the result.)

Its batches hold synthetic scenes (every realism option of pretrain_indoor) and random 96x128 windows of
the HoloLens training frames (00003-00284, resized to a long side of 256 px, the working size of
``model.inference_max_side=256``), the points drawn from each frame's depth map. What differs from
pretrain_indoor, and why (pretrained/RESEARCH.md, "Learning from real frames"):

* real frames: real images, a real sensor's depth and holes, real scene layouts;
* the linear prior in training (``model.prior_fill="linear"``), which pretrain_indoor's model only met at
  inference;
* ``model.prior_gate``: depth = prior + g (PR read-out - prior), g learned per pixel (starts at 1/2), so
  the network can keep the interpolation where it is already right.
"""
import pathlib

from prjax.config import load_config_file

HOLOLENS = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "hololens"


def get_config():
    c = load_config_file(pathlib.Path(__file__).with_name("pretrain_indoor.py"))
    c.init_from = "runs/pretrain_indoor"       # stage 1 (the shipped weights started from its shipped copy)
    c.model.prior_fill = "linear"
    c.model.prior_gate = True
    c.data.mix_path = str(HOLOLENS)
    c.data.mix_frames = ("00003-00284",)
    c.data.mix_fraction = 0.5
    c.data.mix_depth_scale = 1000.0
    c.data.mix_resize_long_side = 256
    c.data.train_size = 400                    # synthetic scenes per epoch, + as many HoloLens windows:
    c.batch_size = 8                           # 100 steps per epoch
    c.num_epochs = 6                           # 600 steps, lr x0.2 every 2 epochs
    c.optim.lr = 5e-4
    c.optim.decay_every_epochs = 2
    return c
