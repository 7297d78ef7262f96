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
"""

BATCH_KEYS = ("rgb", "sparse", "gt", "K")
