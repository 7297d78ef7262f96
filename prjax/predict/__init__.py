"""Dense depth for your own frames with a trained PR-Net.

    python -m prjax.predict --checkpoint runs/nyu --rgb frame.png --sparse frame_sparse.png --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb image/ --sparse velodyne_raw/ --gt groundtruth_depth/ \\
        --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb test/image --sparse test/velodyne_raw \\
        --out submission/ --kitti_submission

Inputs: ``--rgb`` and ``--sparse`` (and optional ``--gt``) are single files or folders. In
folders, frames are matched by file stem (KITTI's ``..._image_...`` / ``..._velodyne_raw_...``
/ ``..._groundtruth_depth_...`` names are matched too), with the folder dataset's rule
(:class:`prjax.data.folder.DepthFiles`): two depth files for one frame (``f0.png`` and
``f0.npy``) are an error naming both. Depth files are 16-bit PNGs with metres = value /
``--depth_scale`` (default 256, the KITTI convention; 1000 for millimetre PNGs) or ``.npy``
arrays in metres; 0 = no measurement. NaN / inf in a ``.npy`` read as 0 too: one
``warning:`` line on stderr counts them, and ``predictions.json`` per frame
(``sparse_nonfinite``, ``gt_nonfinite``). Any image size works (the network pads internally);
the network is compiled once per distinct frame size.

Scale check (:mod:`prjax.data.units`, the rules in full): a wrong ``--depth_scale`` is caught
where the evidence allows. With ``--gt``, sparse points and ground truth must agree where both
exist (median ratio within 1.5x; millimetres read with 256 give 3.91): an error otherwise,
naming the scale that fits. A depth PNG whose median point lies beyond 80 m is an error
(millimetres: ``--depth_scale 1000``). Without ground truth, sparse PNGs that look like
millimetres read with 256 (median >= 5 m while nothing lies beyond 12 m as millimetres, or a
median of 40-80 m) give one ``warning:`` line on stderr, also with ``--quiet``.

Outputs in ``--out``, per frame (named by the RGB file's stem):

* ``<stem>.png``       dense depth, 16-bit PNG, value = round(metres x 256) (KITTI convention);
* ``<stem>.npy``       dense depth, float32 (H, W) metres;
* ``<stem>_panel.png`` RGB, sparse points, predicted depth, plane-index map, confidence map,
                       and ground truth + error map when ``--gt`` is given;
* ``predictions.json`` per-frame sizes, seconds, ``beyond_range`` (PR-Net: the sparse points beyond the
                       model's range, whose measured values the output keeps at their pixels, with
                       the range; a ``warning:`` line on stderr when there are any: :mod:`prjax.depth`)
                       and (with ``--gt``) RMSE / MAE of the network and
                       of the learning-free baselines (linear interpolation, classical fill,
                       nearest neighbour, mean sparse depth) on the same frame, NaN / inf
                       input pixels read as 0; ``files``: every file predict wrote in ``--out``.

``--min_confidence C`` (PR-Net only, 0 <= C <= 1): pixels whose confidence (PR-Net's maximum
softmax probability over the depth planes, eq. 7) is below C are left invalid (0) in the 16-bit
PNG; the ``.npy`` stays dense. ``predictions.json`` records ``min_confidence`` and, per frame,
``kept_fraction`` (the fraction of the frame's pixels kept in the PNG) and, with ``--gt``,
``kept_rmse`` / ``kept_mae`` over the kept pixels with ground truth. How well the confidence
ranks the errors is measured by :mod:`prjax.robustness` (sparsification curves, AUSE).

``--ply`` (with ``--intrinsics``: a file of the 9 numbers of K, row by row, or a folder of one
``<stem>.txt`` per frame, as the folder dataset's ``intrinsics/``; without it ``--ply`` is refused
before any work) adds ``<stem>.ply``: the predicted depth as a coloured point cloud, binary
little-endian PLY in metres in the camera frame (x right, y down, z forward; ``X = (u - cx) z / fx``,
``Y = (v - cy) z / fy``, ``Z = z``), with ``uchar red, green, blue`` from the RGB frame and (PR-Net)
``float confidence``; pixels under ``--min_confidence`` are left out (:mod:`prjax.predict.ply`;
``predictions.json`` records ``intrinsics`` and per frame ``ply_points``). Written through a temporary
file renamed over the target, like ``predictions.json``.

``--kitti_submission`` writes only what the KITTI depth-completion benchmark expects: one
16-bit PNG per input, named like the **sparse** input file (``velodyne_raw``), directly
in ``--out`` (zip the folder's contents to submit).

The output folder (:func:`check_out_dir`, before the network is loaded): ``--out`` must not hold
any input file (rgb, sparse, gt; a link to one counts): refused, whatever the options. A file
there that predict would replace but did not write is refused too, unless ``--overwrite``.
Predict knows its own files by two marks: ``predictions.json`` lists (``"files"``) everything
it wrote in the folder (each frame's files before they are written, carried over from earlier runs), and
every PNG it writes carries the tEXt chunk ``Software: prjax predict`` (ignored by image
readers; the KITTI layout has no predictions.json). Re-running into an earlier output folder
needs no ``--overwrite``. One predict at a time writes a folder (:func:`prjax.checkpoint.folder_lock`, a lock on
the folder itself, freed when its process dies): a second is refused in one line
(:class:`~prjax.errors.FolderBusyError`), and the folder is checked again once the lock is held.

Interruptions: SIGINT / SIGTERM (:class:`~prjax.errors.StopSignals`) finish the frame being predicted,
then ``predictions.json`` lists exactly the frames and files written (``"complete": false``) and the
run stops with one line and exit status 128 + signal (:class:`~prjax.errors.Interrupted`). A second
signal stops at once: ``predictions.json`` then lists the frames finished and every file begun. It is
rewritten before each frame, listing that frame's files too, so even after ``kill -9`` a rerun replaces
them without ``--overwrite``. The same command on an interrupted run's folder (same checkpoint and step,
``--depth_scale`` and ``--min_confidence``) continues: frames recorded with the same input files and
whose outputs are all there are kept, the others predicted. A finished run's folder is predicted again
in full.

Bad input (missing file, RGB and sparse of different sizes, an all-zero sparse map, a wrong
depth scale, an output folder that holds inputs, a checkpoint that does not fit its config)
raises a :class:`~prjax.errors.PRJaxError`; the command line (:mod:`prjax.tools.predict`)
prints it and exits with status 2.

A folder of frames: every frame is read and checked first (as above), and read again when it is predicted,
so memory holds one frame however long the drive. ``predict_frames(..., pipeline=True)`` reads frame i+1
and does its read-out's host work (linear fills, resizes, flat weights: :meth:`prjax.readout.ReadOut.prepare`)
in a background thread while the network runs on frame i, with the same files; it is not the default: on
2 cores the network's threads use both and the overlap made a frame 1.3x slower (bench/RESULTS.md,
2026-12-25). The network is compiled once per distinct frame size (each pass of the read-out: with
``pretrained/outdoor``, three), on the first frame of that size ("compiled for ..." line); the seconds of a
frame (``predictions.json``) are its read-out's, host work included, compilation excluded.

Where things are: :mod:`prjax.predict.frames` (matching and reading the frames),
:mod:`prjax.predict.outdir` (the output folder and ``predictions.json``), :mod:`prjax.predict.run`
(the run: network, files, records), :mod:`prjax.predict.ply` (the point clouds).
"""

from prjax.predict.frames import (check_depth_scale, check_min_confidence, check_ply, load_user_frame,
                                  load_user_frames, match_frames, read_frame_intrinsics)
from prjax.predict.ply import depth_to_points, write_ply
from prjax.predict.outdir import PNG_MARK, PREDICTIONS_FILE, check_out_dir, output_names
from prjax.predict.run import predict_frames

__all__ = ["PNG_MARK", "PREDICTIONS_FILE", "check_depth_scale", "check_min_confidence", "check_out_dir", "check_ply",
           "depth_to_points", "load_user_frame", "load_user_frames", "match_frames", "output_names", "predict_frames",
           "read_frame_intrinsics", "write_ply"]
