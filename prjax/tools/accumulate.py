"""A posed recording -> the folder layout with a semi-dense target (``python -m prjax.accumulate``).

    python -m prjax.accumulate --images rgb/ --clouds sweeps/ --calib cam.yaml --T_cam_lidar camera_to_world.txt \\
        --invert_T --depth_scale 1000 --window 5 --out drive/         # world-frame sweeps (PandaSet)
    python -m prjax.accumulate --images image_02/data --clouds velodyne_points/data --calib 2011_09_26 \\
        --poses oxts/data --pose_format oxts --imu_to_velo 2011_09_26/calib_imu_to_velo.txt --out drive/  # KITTI raw

Every frame with an image gets ``rgb/``, ``sparse/`` (its own sweep: the input, as ``prjax.project`` writes it) and
``gt/`` (the sweeps of frames i-k..i+k moved into its camera, moving objects and show-through removed), ready for
``train.py --config configs/finetune_lidar.py --config.data.path=drive --config.data.holdout_fraction=0``.
The rules: :mod:`prjax.recording.accumulate`; poses: :mod:`prjax.recording.poses`; docs/lidar.md.
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import cli
from prjax.errors import UsageError
from prjax.recording.accumulate import AccumulateSettings
from prjax.recording.poses import POSE_FORMATS
from prjax.recording.run import run_accumulate
from prjax.tools.project import add_folder_arguments, add_output_arguments, folder_inputs, occlusion_setting, settings_from


def build_parser():
    p = cli.parser("python -m prjax.accumulate", "Images + point clouds + calibration + poses -> rgb/, sparse/ "
                   "(each frame's own sweep) and gt/ (its window's sweeps accumulated), K.txt, frames.txt.")
    add_folder_arguments(p)
    p.add_argument("--poses", type=cli.path,
                   help="each cloud's pose (see --pose_format); none: the clouds share one world frame already")
    p.add_argument("--pose_format", default="matrix", choices=POSE_FORMATS,
                   help="matrix: 16 numbers per cloud (a line each, sorted by stem, or <stem>.txt files); tum: "
                        "'t tx ty tz qx qy qz qw' lines, interpolated at --timestamps; oxts: KITTI raw's oxts/data")
    p.add_argument("--pose_frame", default="lidar", choices=("lidar", "camera"),
                   help="matrix / tum poses map this sensor to the world")
    p.add_argument("--timestamps", type=cli.path, help="--pose_format tum: one time per cloud (sorted by stem)")
    p.add_argument("--imu_to_velo", type=cli.path, help="--pose_format oxts: KITTI raw's calib_imu_to_velo.txt")
    p.add_argument("--window", type=int, default=AccumulateSettings().window,
                   help="accumulate the clouds of frames i-k..i+k (sorted by stem; clouds without images count)")
    p.add_argument("--min_confirm", type=int, default=AccumulateSettings().min_confirm,
                   help="moving objects: keep a point of another sweep only if this many other sweeps see it "
                        "(0 = off)")
    p.add_argument("--confirm_margin", type=float, default=AccumulateSettings().confirm_margin,
                   help="the relative depth agreement that confirms a point")
    p.add_argument("--target_occlusion_filter", default="on", metavar="off|on|ALONG,ACROSS,MARGIN",
                   help="the show-through filter on gt/ (--occlusion_filter is the one on sparse/, the input)")
    add_output_arguments(p)
    return p


def _main(args, overrides) -> int:
    if overrides:
        raise UsageError(f"prjax.accumulate takes no --config overrides ({overrides[0]})")
    folder_inputs(args)
    acc = AccumulateSettings(args.window, args.min_confirm, args.confirm_margin,
                             occlusion_setting(args.target_occlusion_filter))
    s = run_accumulate(args.images, args.clouds, args.calib, args.out, settings_from(args), acc,
                       T_cam_lidar=args.T_cam_lidar, invert_T=args.invert_T, poses=args.poses,
                       pose_format=args.pose_format, pose_frame=args.pose_frame, timestamps=args.timestamps,
                       imu_to_velo=args.imu_to_velo, overwrite=args.overwrite, log=None if args.quiet else print)
    if not args.quiet:
        print(f"wrote {s['frames']} frames to {args.out} (targets {s['density_x']:.1f}x as dense as one sweep, median)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
