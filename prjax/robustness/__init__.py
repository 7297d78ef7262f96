"""Robustness of a trained network next to the learning-free baselines: one report.

    python -m prjax.robustness --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2 --out robust/nyu
    python -m prjax.robustness --checkpoint runs/kitti --dataset kitti --data_path /data/kitti --out robust/kitti
    python -m prjax.robustness --checkpoint runs/synthetic_tiny --dataset synthetic --quick --out robust/quick

:func:`run_robustness` scores the network (PR-Net or the direct-regression baseline) and every
learning-free baseline of :data:`prjax.baselines.BASELINES` on the same frames of the evaluation
split and on the same sparse inputs, under changed inputs, and writes ``robustness.md``,
``robustness.json`` and PNG plots into one folder. Numbers are means of the per-frame metrics
(:func:`prjax.metrics.depth_metrics`, the KITTI devkit convention), over the pixels with valid
ground truth (``gt > 0`` and ``<= eval_max_depth`` when set).

Protocols (one pure function each, so each can be tested on a hand-made case):

1. **Density** (the sparsity sweeps of OGNI-DC, Zuo & Deng 2024): ``N`` = 5, 50, 100, 200, 500,
   1000, 5000, 20000 uniform random points of the valid ground truth
   (:func:`prjax.data.sparse.uniform_sparse`), all valid pixels when fewer are valid (the
   report gives the mean number actually drawn).
2. **Patterns** (OMNI-DC's Robust-DC sparse patterns, Zuo et al. 2024): the same point count
   (:data:`Settings.pattern_points`, capped at the valid pixels) as uniform points, as scan
   lines (:func:`prjax.data.sparse.scanline_sparse`) and at image corners, clustered on
   texture like the keypoints of SfM / visual odometry (:func:`prjax.data.sparse.keypoint_sparse`).
3. **Fewer LiDAR beams** (OGNI-DC's 64 -> 32 / 16 / 8-line sweep), when the standard sparse input
   is a LiDAR scan (KITTI's velodyne_raw; synthetic outdoor LiDAR): :func:`find_rings` sorts the
   scan's points into rings and :func:`reduce_beams` keeps every k-th ring (k = 2, 4, 8). The
   ring method, its approximations and what it measures on real KITTI scans are in
   :mod:`prjax.robustness.rings`.
4. **Outliers and noise** (OMNI-DC's Robust-DC noisy inputs): :func:`add_outliers` replaces
   1 / 5 / 10 % of the standard input points (:func:`outlier_count`: rounded, halves up) by
   depths drawn uniformly in [min, max] of the frame's valid ground truth; :func:`add_depth_noise`
   multiplies each point by ``1 + sigma * n``, ``n ~ N(0, 1)``, sigma = 1 / 5 / 10 % (floored at
   1 % of the true depth, so that no point turns into "no measurement").
5. **Confidence calibration** (PR-Net only; its ``confidence`` is the maximum softmax
   probability over the depth planes, eq. 7): sparsification curves and AUSE as in Ilg et al.,
   "Uncertainty Estimates and Multi-Hypotheses Networks for Optical Flow" (ECCV 2018), and a
   reliability diagram, on the standard input (definitions: :mod:`prjax.robustness.calibration`). The
   direct-regression network has no confidence; its report says so and skips this part.

The "standard input" is each frame's own sparse input from the dataset (the seeded evaluation
draw of NYU / synthetic frames, KITTI's velodyne_raw); it is also the 0 % row of the outlier and
noise sweeps, and the input of protocols 3-5.

**Seeding.** The frames are a seeded subset of the evaluation split (:func:`select_frames`);
every random input is drawn from :func:`protocol_rng` (``SeedSequence`` of seed, frame index,
protocol and setting), so all methods see the same input and two runs give identical numbers.

Where things are (a package, one file per job):

* :mod:`prjax.robustness.settings` - :class:`Settings` (:data:`FULL`, :data:`QUICK`) and the seeding
  (:func:`protocol_rng`, :func:`select_frames`);
* :mod:`prjax.robustness.protocols` - protocols 1-4 per frame (density, patterns, beams, outliers and noise)
  and the changed inputs (:func:`add_outliers`, :func:`add_depth_noise`);
* :mod:`prjax.robustness.rings` - the rings of a projected LiDAR scan (protocol 3: method, measurements and
  approximations);
* :mod:`prjax.robustness.calibration` - protocol 5: sparsification curves, AUSE, the reliability diagram;
* :mod:`prjax.robustness.run` - :func:`run_robustness`: frames, scoring, the result dict;
* :mod:`prjax.robustness.report` - ``robustness.md`` (:func:`render_markdown`) and :func:`write_report`;
  :mod:`prjax.robustness.plots` - its PNG plots.

Bad input (no selected frame with ground truth and a sparse input, unknown baselines or
settings, a negative frame count) raises a :class:`~prjax.errors.PRJaxError`; the command line
(:mod:`prjax.tools.robustness`) prints it and exits with status 2.
"""
from prjax.data.sparse import pattern_sparse
from prjax.robustness.calibration import (ause, calibration_frame, reliability, sparsification_curve,
                                          sparsification_fractions)
from prjax.robustness.plots import (plot_beams, plot_density, plot_noise, plot_patterns, plot_reliability,
                                    plot_sparsification)
from prjax.robustness.protocols import add_depth_noise, add_outliers, outlier_count
from prjax.robustness.report import render_markdown, write_report
from prjax.robustness.rings import (KITTI_LIDAR_OFFSET, LidarAlignment, RingScan, align_lidar, find_rings,
                                    lidar_elevations, reduce_beams)
from prjax.robustness.run import run_robustness
from prjax.robustness.settings import FULL, PROTOCOLS, QUICK, REPORT_METRICS, Settings, protocol_rng, select_frames

__all__ = [
    "FULL", "KITTI_LIDAR_OFFSET", "QUICK", "LidarAlignment", "RingScan", "Settings", "add_depth_noise",
    "add_outliers", "align_lidar", "ause", "calibration_frame", "find_rings", "lidar_elevations", "outlier_count",
    "pattern_sparse", "protocol_rng", "reduce_beams", "reliability", "render_markdown", "run_robustness",
    "select_frames", "sparsification_curve", "sparsification_fractions", "write_report",
    "PROTOCOLS", "REPORT_METRICS", "plot_beams", "plot_density", "plot_noise", "plot_patterns", "plot_reliability",
    "plot_sparsification",
]
