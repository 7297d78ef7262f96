"""Base config of the ablation study (``python -m prjax.study``): the shared budget.

Every variant of the study (plane setups, number of planes, guided filter,
confidence, direct regression) starts from this config and changes one
``model`` / ``loss`` field; all runs of all variants share the data, the
image size, the number of steps and the optimiser. The budget is sized so
that 10 trained variants x 3 seeds fit well under two hours on a 2-core CPU:
measured on an idle 2-core machine, 0.44 s per step at 64x64, batch 4, and
~2.5 minutes per run including compilation and scoring (STUDY.md records the
wall time of the actual run). At this budget the full model beats the
learning-free baselines on RMSE (one seed: 0.55 m vs 0.76 m for the classical
fill, 0.63 m nearest neighbour); at the previous 120 steps at 64x96 it did not
(0.79 m vs 0.70 m), so fewer steps would compare under-trained networks.

The network and the loss are exactly the paper's (ResNet-18 encoder, D=8, UR,
channel-wise guided filter, confidence-weighted residual loss). What shrinks:
images (64x64 synthetic indoor scenes, 64 uniform sparse points = 1.6% of
the pixels), the training set and the number of steps. The schedule keeps the
paper's shape: Adam 1e-3 (wd 1e-6), lr x0.2 at 1/4, 1/2 and 3/4 of training
(paper: every 5 of 20 epochs; here: every epoch of 4).

The validation split inside training is kept minimal (``data.val_size`` =
one batch, evaluated once at the end): the study evaluates every final
checkpoint itself on one common held-out set (``study.*`` below), so all
variants and seeds see the same images and the same sparse samples.
"""
import ml_collections

from prjax.config import base_config

STEPS = 300          # optimiser steps per run (~0.45 s each at 64x64 on an idle 2-core CPU)
BATCH = 4


def get_config():
    c = base_config()
    c.data.dataset = "synthetic"
    c.data.scene = "indoor"
    c.data.height = 64
    c.data.width = 64
    c.data.num_sparse = 64                     # 1.6% of the pixels (NYU: 500 of 304x228 = 0.7%)
    c.batch_size = BATCH
    c.num_epochs = 4
    c.data.train_size = STEPS // c.num_epochs * BATCH   # distinct scenes; each seen num_epochs times
    c.optim.decay_every_epochs = 1             # lr x0.2 at 25/50/75% of training, as the paper's 5/20
    c.data.val_size = BATCH                    # the in-training validation: one batch, once
    c.eval_every_epochs = c.num_epochs
    c.num_val_pictures = 0
    c.log_every_steps = 10
    c.checkpoint_every_steps = 0               # epoch ends only
    c.keep_checkpoints = 1
    c.progress_bar = False
    return c


def get_study_settings():
    """Settings of the study itself (not part of the locked training schema)."""
    s = ml_collections.ConfigDict()
    s.seeds = (0, 1, 2)           # config.seed of the runs: init, training scenes, augmentation, sparse draws
    s.eval_seed = 100             # data seed of the common held-out set (val split; differs from training)
    s.eval_images = 32            # held-out synthetic images every run is scored on
    s.eval_batch = 4
    return s
