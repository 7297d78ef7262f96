"""Dense depth for your own frames (``python -m prjax.predict`` / ``prjax-predict``).

    python -m prjax.predict --checkpoint runs/nyu --rgb frame.png --sparse frame_sparse.png --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb image/ --sparse velodyne_raw/ --gt groundtruth_depth/ \\
        --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb test/image --sparse test/velodyne_raw \\
        --out submission/ --kitti_submission
    python -m prjax.predict --checkpoint runs/nyu --rgb rgb/ --sparse sparse/ --out pred/ --min_confidence 0.5
    python -m prjax.predict --checkpoint indoor --rgb rgb/ --sparse sparse/ --out pred/ --ply --intrinsics K.txt
    python -m prjax.predict --checkpoint runs/nyu --rgb rgb/ --sparse sparse/ --depth_scale 1000 --out pred/ \\
        --overwrite                     # millimetre PNGs; replace files in pred/ that prjax did not write

Inputs, outputs and formats: :mod:`prjax.predict`.
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import cli
from prjax.data.pipeline import Holdout
from prjax.predict import (check_depth_scale, check_min_confidence, check_out_dir, check_ply, match_frames,
                           predict_frames, read_frame_intrinsics)


def build_parser():
    p = cli.parser("python -m prjax.predict", "Dense depth for your own RGB + sparse depth frames "
                   "(16-bit PNG / .npy).")
    cli.add_checkpoint_arguments(p)
    p.add_argument("--rgb", type=cli.path, required=True, help="an image file or a folder of images")
    p.add_argument("--sparse", type=cli.path, required=True,
                   help="a sparse depth file (16-bit PNG or .npy) or a folder")
    p.add_argument("--gt", type=cli.path, help="optional ground truth (file or folder) for error maps and RMSE")
    p.add_argument("--depth_scale", type=float, default=256.0, help="16-bit PNG value per metre (inputs)")
    p.add_argument("--out", type=cli.path, required=True, help="output folder")
    p.add_argument("--kitti_submission", action="store_true",
                   help="only 16-bit PNGs named like the sparse inputs (KITTI benchmark layout)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files in --out that prjax predict did not write (it never writes into a folder "
                        "that holds an input file)")
    p.add_argument("--no_panels", action="store_true", help="skip the colourised panels")
    p.add_argument("--min_confidence", type=float, default=None, metavar="C",
                   help="PR-Net only: leave pixels with confidence (max softmax probability) < C invalid (0) in "
                        "the 16-bit PNG (the .npy stays dense); predictions.json records the kept fraction")
    p.add_argument("--holdout", type=float, default=0.0, metavar="F",
                   help="no ground truth: hold a seeded fraction F (0 < F < 1) of each frame's sparse points out of "
                        "the input and report RMSE / MAE (network and baselines) on them; 0 = off")
    p.add_argument("--ply", action="store_true",
                   help="also write <stem>.ply per frame: the depth as a coloured point cloud (binary PLY, metres, "
                        "camera frame x right / y down / z forward, RGB colour and confidence); needs --intrinsics")
    p.add_argument("--intrinsics", type=cli.path, metavar="K",
                   help="for --ply: a text file of the 9 numbers of K (row by row) for every frame, or a folder of "
                        "one <stem>.txt per frame (named like the RGB files)")
    p.add_argument("--quiet", action="store_true")
    return p


def _main(args, overrides) -> int:
    check_ply(args.ply, args.intrinsics, args.kitti_submission)
    check_min_confidence(args.min_confidence)        # the ranges before any file is read
    check_depth_scale(args.depth_scale)
    if args.holdout:
        Holdout(None, args.holdout)                       # the range, before anything is read
    frames = match_frames(args.rgb, args.sparse, args.gt)
    check_out_dir(frames, args.out, kitti_submission=args.kitti_submission, panels=not args.no_panels,
                  overwrite=args.overwrite, ply=args.ply)   # before the network is loaded
    if args.ply:
        read_frame_intrinsics(args.intrinsics, frames)
    ck = cli.load_network(args, overrides)
    predict_frames(ck, frames, args.out, depth_scale=args.depth_scale, kitti_submission=args.kitti_submission,
                   panels=not args.no_panels, min_confidence=args.min_confidence, overwrite=args.overwrite,
                   holdout=args.holdout, verbose=not args.quiet, ply=args.ply, intrinsics=args.intrinsics)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
