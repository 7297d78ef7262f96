"""Robustness report of a checkpoint next to the baselines (``python -m prjax.robustness``).

    python -m prjax.robustness --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2 --out robust/nyu
    python -m prjax.robustness --checkpoint runs/kitti --dataset kitti --data_path /data/kitti --out robust/kitti
    python -m prjax.robustness --checkpoint runs/synthetic_tiny --dataset synthetic --quick --out robust/quick

What is measured and how: :mod:`prjax.robustness`. Writes ``robustness.md``, ``robustness.json``
and PNG plots into ``--out`` (checked first: report files there that it did not write are replaced only
with ``--overwrite``).
"""
from __future__ import annotations

import shlex
import sys
from typing import Sequence

from prjax import cli
from prjax.errors import UsageError
from prjax.evaluate import BASELINE_METHODS, DATASET_DEFAULTS
from prjax.robustness import run_robustness


def build_parser():
    p = cli.parser("python -m prjax.robustness", "Robustness of a checkpoint next to the learning-free baselines: "
                   "density, pattern, LiDAR-beam, outlier and noise sweeps and PR-Net's confidence calibration "
                   "(sparsification / AUSE, reliability diagram), as one report.")
    cli.add_checkpoint_arguments(p)
    p.add_argument("--dataset", choices=tuple(DATASET_DEFAULTS), help="evaluation data (None = the config's)")
    p.add_argument("--data_path", type=cli.path, help="dataset root (nyu, kitti) or frame folder (folder)")
    p.add_argument("--out", type=cli.path, required=True, help="output folder of the report")
    p.add_argument("--overwrite", action="store_true",
                   help="replace report files in --out that prjax robustness did not write (its own are always "
                        "replaced)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 2 frames and a subset of the settings (densities 5/50/500/5000, every 2nd and "
                        "4th ring, 5 %% outliers, 5 %% noise)")
    p.add_argument("--max_frames", type=int, default=None,
                   help="frames of the evaluation split, a seeded subset (default 10, --quick 2; 0 = all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the frame subset and of every sparse draw")
    p.add_argument("--lidar", default="auto", choices=("auto", "yes", "no"),
                   help="is the standard sparse input a LiDAR scan (runs the fewer-beams sweep)? auto: yes for "
                        "KITTI and synthetic outdoor LiDAR")
    p.add_argument("--baselines", default=",".join(BASELINE_METHODS),
                   help="comma-separated learning-free baselines to score ('' = none)")
    p.add_argument("--height", type=int, default=0, help="evaluation crop height (0 = the dataset's)")
    p.add_argument("--width", type=int, default=0, help="evaluation crop width (0 = the dataset's)")
    p.add_argument("--depth_scale", type=float, default=None,
                   help="folder data: 16-bit PNG value per metre (default: the config's data.depth_scale, 256)")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    command = shlex.join(["python", "-m", "prjax.robustness"] + argv)

    def body(args, overrides) -> int:
        if args.max_frames is not None and args.max_frames < 0:
            raise UsageError(f"--max_frames must be >= 0 (0 = all frames), got {args.max_frames}")
        ck = cli.load_network(args, overrides)
        run_robustness(ck, args.out, dataset=args.dataset, data_path=args.data_path, height=args.height,
                       width=args.width, quick=args.quick, max_frames=args.max_frames, seed=args.seed,
                       lidar=args.lidar, baselines=tuple(b for b in args.baselines.split(",") if b),
                       depth_scale=args.depth_scale, command=command, verbose=not args.quiet,
                       overwrite=args.overwrite)
        return 0

    return cli.run(body, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
