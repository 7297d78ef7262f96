"""Evaluate a checkpoint next to the baselines (``python evaluate.py`` / ``prjax-evaluate``).

    python evaluate.py --checkpoint runs/synthetic_tiny                 # config saved by training
    python evaluate.py --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2
    python evaluate.py --checkpoint runs/kitti/best/12000 --dataset kitti --data_path /data/kitti \\
        --regression_checkpoint runs/kitti_regression --out eval/kitti
    python evaluate.py --baselines_only --dataset kitti --data_path /data/kitti   # no network

What is measured and how: :mod:`prjax.evaluate`. Outputs go to ``--out`` (default
``<workdir>/eval/<dataset>``, or ``eval/<dataset>`` without a work directory).
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import checkpoint as ckpt_lib
from prjax import cli
from prjax.config import apply_overrides, base_config, load_config_file
from prjax.data import pipeline
from prjax.evaluate import BASELINE_METHODS, DATASET_DEFAULTS, evaluate, prepare_data_config
from prjax.errors import UsageError
from prjax.paths import absolute


def build_parser():
    p = cli.parser("evaluate.py", "Evaluate a PR-Net checkpoint next to the learning-free baselines (linear "
                   "interpolation, classical fill, nearest neighbour, mean sparse depth) and optionally the "
                   "direct-regression network.")
    cli.add_checkpoint_arguments(p, required=False)
    p.add_argument("--regression_checkpoint", type=cli.path, help="a direct-regression baseline run to add")
    p.add_argument("--baselines_only", action="store_true", help="no network: only the learning-free baselines")
    p.add_argument("--baselines", default=",".join(BASELINE_METHODS),
                   help="comma-separated learning-free baselines to show ('' = none)")
    p.add_argument("--dataset", choices=tuple(DATASET_DEFAULTS), help="evaluation data (None = the config's)")
    p.add_argument("--data_path", type=cli.path, help="dataset root (nyu, kitti) or frame folder (folder)")
    p.add_argument("--height", type=int, default=0,
                   help="evaluation height (0 = the dataset's): a crop of the frame (NYU: of the frame scaled by "
                        "at most 1.05 to cover it, the paper's protocol); larger than the frame is refused")
    p.add_argument("--width", type=int, default=0, help="evaluation width (0 = the dataset's); as --height")
    p.add_argument("--depth_scale", type=float, default=None,
                   help="folder data: 16-bit PNG value per metre (default: the config's data.depth_scale, 256; "
                        "1000 for millimetre PNGs)")
    p.add_argument("--holdout", type=float, default=0.0,
                   help="score on a seeded fraction F (0 < F < 1) of each frame's valid sparse points, held out of "
                        "the input, instead of the ground truth (sparse data without ground truth, e.g. a LiDAR "
                        "scan); 0 = off")
    p.add_argument("--max_images", type=int, default=0, help="evaluate only the first N frames (0 = all)")
    p.add_argument("--batch_size", type=int, default=1, help="frames per compiled call")
    p.add_argument("--units", default="auto", choices=("auto", "nyu", "kitti"),
                   help="table units: nyu = m and %%, kitti = mm and 1/km; auto = by dataset")
    p.add_argument("--out", type=cli.path, help="output folder for metrics.json / metrics.txt "
                                                "(None = <workdir>/eval/<dataset>, or eval/<dataset> here for a shipped model or a bare checkpoint)")
    p.add_argument("--quiet", action="store_true")
    return p


def _main(args, overrides) -> int:
    if not args.baselines_only and not args.checkpoint:
        raise UsageError("--checkpoint is required (or --baselines_only for the learning-free baselines)")
    ck = None
    if not args.baselines_only:
        ck = cli.load_network(args, overrides)
        cfg = ck.config
    else:
        cfg = apply_overrides(load_config_file(args.config) if args.config else base_config(), overrides)
    reg = ckpt_lib.load_checkpoint(args.regression_checkpoint, None, args.which) if args.regression_checkpoint \
        else None
    if args.holdout:
        pipeline.Holdout(None, args.holdout)             # the range, before anything is read
    cfg = prepare_data_config(cfg, args.dataset, args.data_path, args.height, args.width, overrides,
                              args.depth_scale)
    out = args.out
    if out is None:
        own = ck is not None and ck.workdir is not None and not ckpt_lib.is_shipped(ck.workdir)
        base = ck.workdir / "eval" if own else absolute("eval")    # shipped models' folders stay as shipped
        out = base / cfg.data.dataset
    baselines = tuple(b for b in args.baselines.split(",") if b)
    evaluate(cfg, ck, regression=reg, baselines=baselines, out_dir=out, batch_size=args.batch_size,
             max_images=args.max_images, units=args.units, holdout=args.holdout, verbose=not args.quiet)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
