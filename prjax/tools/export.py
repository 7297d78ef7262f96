"""Serialise a trained network with ``jax.export`` (``python -m prjax.export`` / ``prjax-export``).

    python -m prjax.export --checkpoint runs/nyu --out prnet_nyu.jaxexport --height 228 --width 304
    python -m prjax.export --checkpoint runs/kitti --out prnet_kitti.jaxexport --height 352 --width 1216 \\
        --platforms cpu,cuda

The file format and how to load it without prjax: :mod:`prjax.export`.
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import cli
from prjax.export import check_out_file, export_checkpoint, save_exported


def build_parser():
    p = cli.parser("python -m prjax.export", "Serialise the PR-Net inference function (jax.export, StableHLO, "
                   "symbolic batch) with its weights and metadata into one file.")
    cli.add_checkpoint_arguments(p)
    p.add_argument("--out", type=cli.path, required=True, help="output file, e.g. model.jaxexport")
    p.add_argument("--height", type=int, required=True, help="frame height of this export")
    p.add_argument("--width", type=int, required=True, help="frame width of this export")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out file that is not a prjax export (an earlier export is replaced "
                        "without it)")
    p.add_argument("--platforms", default="", help="comma-separated, e.g. cpu,cuda (default: current backend)")
    return p


def _main(args, overrides) -> int:
    check_out_file(args.out, args.overwrite)                # before the network is loaded
    ck = cli.load_network(args, overrides)
    plats = [s.strip() for s in args.platforms.split(",") if s.strip()] or None
    exp, weights, meta = export_checkpoint(ck, args.height, args.width, plats)
    p = save_exported(args.out, exp, weights, meta, overwrite=args.overwrite)
    print(f"wrote {p} ({p.stat().st_size / 1e6:.1f} MB): {meta['model']} step {meta['step']}, "
          f"inputs rgb (b, {args.height}, {args.width}, 3), sparse (b, {args.height}, {args.width}, 1), "
          f"batch symbolic, platforms {meta['platforms']}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
