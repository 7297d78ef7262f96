"""Train PR-Net (``python train.py`` / ``prjax-train``).

    python train.py                                        # tiny synthetic run (a few minutes on CPU)
    python train.py --config configs/synthetic.py          # NYU-sized synthetic data
    python train.py --config configs/nyu.py --config.data.path /data/nyudepthv2
    python train.py --config configs/kitti.py --config.data.path /data/kitti --workdir runs/kitti
    python train.py --config.batch_size=8 --config.max_steps=100     # any field can be overridden
    python train.py --workdir runs/synthetic_tiny --plots_only       # redraw the plots of a run

Re-running with the same --workdir resumes from its latest checkpoint. The default work
directory is runs/<config name> under the current directory.

Multi-process (one command per process, same config and a shared --workdir):

    python train.py --config configs/nyu.py --workdir /shared/runs/nyu \\
        --coordinator_address host0:12345 --num_processes 2 --process_id 0    # on host0
    python train.py ...same... --process_id 1                                 # on host1
    PRJAX_DISTRIBUTED=1 srun python train.py ...      # SLURM / Cloud TPU: JAX detects the rest

(--coordinator_address etc. are short for --config.distributed.*; the environment
variables PRJAX_/JAX_COORDINATOR_ADDRESS, _NUM_PROCESSES and _PROCESS_ID work too.)
Outputs in the workdir: config.json, train.jsonl, val.jsonl, checkpoints/, best/,
plots/*.png, samples/*.png.
"""
from __future__ import annotations

import logging
import sys
from typing import Sequence

from absl import logging as absl_logging

from prjax import cli, train
from prjax.config import CONFIG_DIR, apply_overrides, load_config_file
from prjax.errors import UsageError
from prjax.paths import absolute

DEFAULT_CONFIG = CONFIG_DIR / "synthetic_tiny.py"


def build_parser():
    p = cli.parser("train.py", __doc__.split("\n\n")[0])
    p.add_argument("--config", type=cli.path, default=DEFAULT_CONFIG,
                   help="config file (a get_config() module), or a shipped config by name from any directory "
                        "(nyu, or configs/nyu.py: prjax.config.CONFIG_DIR); override fields with "
                        "--config.<field>=value")
    p.add_argument("--workdir", type=cli.path, default=None,
                   help="run directory (checkpoints, logs, plots); default runs/<config name>")
    p.add_argument("--plots_only", action="store_true", help="only redraw the plots of an existing --workdir")
    p.add_argument("--coordinator_address", help="multi-process run: host:port of process 0's coordinator")
    p.add_argument("--num_processes", type=int, help="multi-process run: number of processes")
    p.add_argument("--process_id", type=int, help="multi-process run: this process's id, 0..num_processes-1")
    p.add_argument("--coordinator_timeout", type=float,
                   help="multi-process run: seconds to wait for the coordinator and every process "
                        "(distributed.coordinator_timeout, default 300)")
    p.add_argument("--distributed", action="store_true", default=None,
                   help="join a multi-process run; with no address JAX auto-detects the cluster "
                        "(SLURM, Cloud TPU, Open MPI, ...)")
    p.add_argument("--verbose", action="store_true", help="show the INFO logs of JAX and orbax")
    return p


def apply_distributed_arguments(config, args) -> None:
    """--coordinator_address / --num_processes / --process_id / --coordinator_timeout / --distributed ->
    config.distributed."""
    d = config.distributed
    given = {"coordinator_address": args.coordinator_address, "num_processes": args.num_processes,
             "process_id": args.process_id}
    for k, v in given.items():
        if v is not None:
            d[k] = v
    if args.coordinator_timeout is not None:
        if not args.coordinator_timeout > 0:
            raise UsageError(f"--coordinator_timeout must be > 0 seconds, got {args.coordinator_timeout:g}")
        d.coordinator_timeout = float(args.coordinator_timeout)
    if args.distributed is not None:
        d.enabled = bool(args.distributed)
    elif any(v is not None for v in given.values()):
        d.enabled = True


def _main(args, overrides) -> int:
    workdir = args.workdir or absolute("runs") / args.config.stem
    if args.plots_only:
        if not workdir.is_dir():
            raise UsageError(f"--plots_only: no run directory {workdir}")
        paths = train.make_plots(workdir)
        if not paths:
            raise UsageError(f"--plots_only: no train.jsonl / val.jsonl in {workdir}")
        for p in paths:
            print(f"wrote {p}")
        return 0
    if not args.verbose:             # orbax/jax INFO chatter only with --verbose
        absl_logging.set_verbosity(absl_logging.WARNING)
        logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)   # "no TPU" notices
    config = apply_overrides(load_config_file(args.config), overrides)
    apply_distributed_arguments(config, args)
    train.maybe_initialize_distributed(config)   # before anything touches a device
    train.train_and_evaluate(config, workdir)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
