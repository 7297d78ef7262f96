"""Data sources and batching.

Conventions (shared by every source, the pipeline, the model and the losses):

A **Sample** is a dict of numpy arrays for one frame:
  ``rgb``    (H, W, 3) float32 in [0, 1]
  ``sparse`` (H, W, 1) float32 sparse depth in metres, 0 = no measurement
  ``gt``     (H, W, 1) float32 ground-truth depth in metres, 0 = invalid
  ``K``      (3, 3)    float32 pinhole intrinsics of this (cropped) frame
  ``name``   str       a stable identifier (file stem or ``synthetic/<seed>/<i>``)

A **Batch** stacks samples along a leading axis B: ``rgb`` (B, H, W, 3),
``sparse`` (B, H, W, 1), ``gt`` (B, H, W, 1), ``K`` (B, 3, 3); ``name`` stays a
list on the host and never enters a compiled step.

Depth is in metres everywhere inside prjax; units change only at the edges
(16-bit PNG = m x 256, KITTI tables in mm and 1/km).

Sources (each implements the dataset protocol ``len(ds)`` and
``ds.get(index, epoch=0) -> Sample``, deterministic in (seed, index, epoch);
evaluation splits ignore ``epoch`` and draw their sparse points from
``sparse.eval_rng(index, seed)``, so every evaluation sees the same input):

* ``synthetic.SyntheticDataset`` - procedural indoor (NYU-like) / outdoor
  (KITTI-like) RGB-D scenes, the embedded default (no download).
* ``nyu.NYUDataset`` - NYU Depth V2 h5 files (sparse-to-dense / NLSPN layout).
* ``kitti.KITTIDataset`` - KITTI Depth Completion (official train/val tree,
  ``selval`` = depth_selection/val_selection_cropped, ``lidar`` = lidar_frames).
* ``folder.FolderDataset`` / ``folder.load_frame`` - the user's own frames
  (``image/``, ``sparse/``, optional ``gt/`` and ``intrinsics/``, matched by stem).

``pipeline.make_dataset(config.data, split, seed)`` picks one from the config;
``pipeline.BatchIterator`` batches it with background prefetch, per-epoch
shuffling, sharding and exact resume (``state()`` / ``restore()``).  Bad input
raises :class:`prjax.errors.DataError` (a ``ValueError``) naming the file.
"""

BATCH_KEYS = ("rgb", "sparse", "gt", "K")
# Stacked when the samples carry them: ``prior`` (H, W, 1), the host's linear interpolation of the
# points that ``model.prior_fill="linear"`` feeds the prior branch (:class:`pipeline.LinearPrior`), and
# ``flat_weight`` (H, W, 1), the pull of the training depth to it on flat triangles (``loss.flat_spread``);
# ``spread`` (H, W, 1), the flatness of the points' triangles, the gate's input (``model.gate_spread``).
OPTIONAL_KEYS = ("prior", "flat_weight", "spread")
