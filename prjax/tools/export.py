"""Serialise a trained network (``python -m prjax.export`` / ``prjax-export``): a ``jax.export`` file
(StableHLO, reloaded by JAX) or an ONNX graph (``--format onnx``, for ONNX Runtime / TensorRT).

    python -m prjax.export --checkpoint runs/nyu --out prnet_nyu.jaxexport --height 228 --width 304
    python -m prjax.export --checkpoint runs/kitti --out prnet_kitti.jaxexport --height 352 --width 1216 \\
        --platforms cpu,cuda
    python -m prjax.export --checkpoint indoor --format onnx --out indoor.onnx --height 480 --width 640

The file formats and how to load them: :mod:`prjax.export`.
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import cli
from prjax.errors import UsageError
from prjax.export import check_out_file, export_checkpoint, export_onnx, save_exported, save_onnx

FORMATS = ("jaxexport", "onnx")


def build_parser():
    p = cli.parser("python -m prjax.export", "Serialise the PR-Net inference function with its weights into one "
                   "file: jaxexport (jax.export StableHLO, symbolic batch, reloaded by JAX) or onnx (an ONNX graph "
                   "for ONNX Runtime / TensorRT; needs the optional packages: pip install -c constraints.txt -e "
                   "'.[onnx]' && pip install -c constraints.txt --no-deps jax2onnx).")
    cli.add_checkpoint_arguments(p)
    p.add_argument("--out", type=cli.path, required=True, help="output file, e.g. model.jaxexport or model.onnx")
    p.add_argument("--format", choices=FORMATS, default="jaxexport",
                   help="jaxexport: a jax.export file; onnx: an ONNX graph (opset 23) with the weights inside, "
                        "inputs rgb (B,H,W,3) in [0,1], sparse (B,H,W,1) metres and, for a model with "
                        "model.prior_fill=linear, prior (B,H,W,1) metres; outputs depth (B,H,W,1) metres and "
                        "confidence (B,H,W,1); host-side settings run in prjax.export.onnx_inputs/onnx_outputs")
    p.add_argument("--height", type=int, required=True,
                   help="frame height. Both formats have FIXED height and width: other sizes are refused "
                        "(export once per frame size). jaxexport takes frames of exactly this size; onnx runs at "
                        "the model's working size for it (model.inference_max_side: 480x640 -> 192x256 for "
                        "pretrained/indoor)")
    p.add_argument("--width", type=int, required=True, help="frame width (fixed, see --height)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out file that is not a prjax export (an earlier export is replaced "
                        "without it)")
    p.add_argument("--batch", type=int, default=1,
                   help="onnx: the graph's FIXED batch size (the converter cannot export a symbolic one); "
                        "jaxexport: ignored, its batch is symbolic (any size)")
    p.add_argument("--platforms", default="", help="jaxexport: comma-separated, e.g. cpu,cuda (default: current "
                                                   "backend)")
    return p


def _main(args, overrides) -> int:
    check_out_file(args.out, args.overwrite, "." + args.format)    # before the network is loaded
    ck = cli.load_network(args, overrides)
    if args.format == "onnx":
        if args.platforms:
            raise UsageError("--platforms is for --format jaxexport (an ONNX graph runs wherever ONNX Runtime does)")
        proto, meta = export_onnx(ck, args.height, args.width, args.batch)
        p = save_onnx(args.out, proto, overwrite=args.overwrite)
        ins = ", ".join(f"{n} ({meta['batch']}, {meta['height']}, {meta['width']}, {3 if n == 'rgb' else 1})"
                        for n in meta["inputs"])
        size = (f"{meta['height']}x{meta['width']} (the working size of {args.height}x{args.width} frames)"
                if (meta["height"], meta["width"]) != (args.height, args.width) else f"{args.height}x{args.width}")
        print(f"wrote {p} ({p.stat().st_size / 1e6:.1f} MB): ONNX opset {meta['opset']}, {meta['model']} step "
              f"{meta['step']}, batch {meta['batch']}, {size}, height and width fixed; inputs {ins}; outputs "
              f"{', '.join(meta['outputs'])}")
        return 0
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
