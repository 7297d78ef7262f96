"""The shipped indoor model (pretrained/indoor): PR-Net trained on the embedded synthetic world only.

    python train.py --config configs/pretrain_indoor.py          # -> runs/pretrain_indoor (resumable)
    python -m prjax.tools.ship --checkpoint runs/pretrain_indoor --which latest --out pretrained/indoor \
        --config.model.prior_fill=linear --config.model.inference_max_side=256

One command on a 2-core CPU, no download: 600 steps, 15-30 minutes (pretrained/indoor/MODEL.md
gives the measured time). What makes it transfer to real frames from sensors it has never seen
was found by measurement, one change at a time (pretrained/RESEARCH.md):

* the network (prjax's options on top of the paper's PR-Net: ResNet-18 encoder, decoders P and R,
  D = 8 UR planes, guided filter, confidence-weighted residual loss):
  - ``model.prior = "pyramid"``: a dense first-order push-pull interpolation of the sparse points
    as a fourth input (prjax/prior.py), so the network does not have to learn to interpolate at
    the density and resolution it was trained at;
  - ``model.prior_skip``: the heads start from that prior and learn corrections;
  - ``loss.residual_from_depth = "reachable"``: L_D trains the residual only where half a plane
    step can fix the depth (otherwise it drives the residual's tanh into saturation);
* the data (prjax/data/synthetic.py, sensor.py): cluttered rooms 2-10 m deep with natural and
  decal textures, a structured-light sensor model (noise ~ z^2, quantisation, holes) for the
  ground truth and the points drawn from it, camera effects, 0.15-3 % of the pixels as sparse
  points (50 to 5000 points at 640x480) in uniform, scan-line and keypoint patterns, the RGB
  blanked in 30 % of the frames;
* the length: 600 steps (a 3200-step schedule did not transfer better, RESEARCH.md finding 8);
* at inference (set when shipping; they do not change the weights): ``model.prior_fill="linear"``
  (the prior branch gets the Delaunay interpolation of the points) and
  ``model.inference_max_side=256`` (larger frames run at a long side of 256 px, twice the training
  size, and the outputs are resized back), RESEARCH.md findings 6 and 7.
"""
from prjax.config import base_config

STEPS = 600


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "indoor"
    c.data.height = 96
    c.data.width = 128
    c.data.num_sparse = 89                     # validation: NYU's density at 304x228 (500 points, 0.72 %)
    c.data.sparse_density_range = (0.0015, 0.03)
    c.data.sparse_patterns = ("uniform", "scanlines", "keypoints")
    c.data.sensor_effects = True
    c.data.appearance_aug = True
    c.data.clutter = True
    c.data.rgb_dropout = 0.3                   # blank RGB in 30 % of the samples: lean on the sparse points (E6b)
    c.data.num_workers = 2                     # the realism options cost ~10 ms per frame at 96x128
    c.data.prefetch = 4
    c.batch_size = 8
    c.num_epochs = 6
    c.data.train_size = STEPS // c.num_epochs * c.batch_size     # 800 scenes, each seen 6 times
    c.optim.decay_every_epochs = 2             # lr x0.2 at 1/3 and 2/3 of training
    c.data.val_size = 16
    c.eval_every_epochs = 2
    c.num_val_pictures = 2
    c.log_every_steps = 20
    c.checkpoint_every_steps = 50              # resumable: at most 50 steps are lost to a kill -9
    c.keep_checkpoints = 2
    c.progress_bar = True

    c.model.prior = "pyramid"
    c.model.prior_skip = True
    c.loss.residual_from_depth = "reachable"
    return c
