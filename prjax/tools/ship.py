"""Make a shipped model from a training run (``python -m prjax.ship``, ``prjax-ship``).

    python -m prjax.ship --checkpoint runs/pretrain_indoor --out pretrained/indoor \\
        --command "python train.py --config configs/pretrain_indoor.py"

Writes ``--out`` as a slim work directory that ``--checkpoint <out>`` (or just the folder name, for a
folder under the repository's ``pretrained/``) loads like any run: ``config.json`` and
``checkpoints/<step>/`` with the parameters and BatchNorm statistics only (no optimiser state), plus
the run's ``train.jsonl`` / ``val.jsonl`` and ``MODEL.md`` (the command, the git revision, the size).
An existing ``--out`` is never overwritten.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from typing import Sequence

import jax

from prjax import checkpoint as ckpt_lib
from prjax import cli
from prjax.errors import OutputError


def _git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ckpt_lib.PRETRAINED_DIR.parent, capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ckpt_lib.PRETRAINED_DIR.parent, capture_output=True, text=True,
                               timeout=10).stdout.strip()
        return (rev or "unknown") + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def build_parser():
    p = cli.parser("python -m prjax.ship", "Write a trained network as a slim, shippable work directory.")
    cli.add_checkpoint_arguments(p)
    p.add_argument("--out", type=cli.path, required=True, help="output folder (must not exist)")
    p.add_argument("--command", default="", help="the command that trained the run (recorded in MODEL.md)")
    p.add_argument("--revision", default="", help="git revision of the training code (default: this checkout's)")
    return p


def _main(args, overrides) -> int:
    if args.out.exists():
        raise OutputError(f"{args.out} exists already: shipped weights are never overwritten (git keeps every "
                          "copy); choose a new folder")
    ck = cli.load_network(args, overrides)
    out = ckpt_lib.save_inference_checkpoint(ck, args.out)
    for name in ("train.jsonl", "val.jsonl"):
        if ck.workdir is not None and (ck.workdir / name).is_file():
            shutil.copy2(ck.workdir / name, out / name)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    n_params = sum(int(x.size) for x in jax.tree.leaves(ck.variables["params"]))
    (out / "MODEL.md").write_text(
        f"# {out.name}\n\n"
        f"- trained by: `{args.command or 'unknown'}`\n"
        f"- git revision of the training code: {args.revision or _git_revision()}\n"
        f"- checkpoint: step {ck.step} of `{ck.path}` ({args.which})\n"
        f"- network: {ck.config.model.name}, D = {ck.config.model.num_planes} {ck.config.model.plane_setup} planes, "
        f"prior {ck.config.model.get('prior', 'none')}, {n_params / 1e6:.2f} M parameters\n"
        f"- files: config.json, checkpoints/{ck.step}/ (parameters and BatchNorm statistics, float32), "
        f"train.jsonl, val.jsonl; {size / 1e6:.1f} MB in all\n")
    print(f"wrote {out} ({size / 1e6:.1f} MB): {ck.label}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
