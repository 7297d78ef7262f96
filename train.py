"""Train PR-Net.

    python train.py                                        # tiny synthetic run (a few minutes on CPU)
    python train.py --config configs/synthetic.py          # NYU-sized synthetic data
    python train.py --config configs/nyu.py --config.data.path /data/nyudepthv2
    python train.py --config configs/kitti.py --config.data.path /data/kitti --workdir runs/kitti
    python train.py --config.batch_size=8 --config.max_steps=100     # any field can be overridden
    python train.py --workdir runs/synthetic_tiny --plots_only       # redraw the plots of a run

Re-running with the same --workdir resumes from its latest checkpoint.

Multi-process (one command per process, same config and a shared --workdir):

    python train.py --config configs/nyu.py --workdir /shared/runs/nyu \
        --coordinator_address host0:12345 --num_processes 2 --process_id 0    # on host0
    python train.py ...same... --process_id 1                                 # on host1
    PRJAX_DISTRIBUTED=1 srun python train.py ...      # SLURM / Cloud TPU: JAX detects the rest

(--coordinator_address etc. are short for --config.distributed.*; the
environment variables PRJAX_/JAX_COORDINATOR_ADDRESS, _NUM_PROCESSES and
_PROCESS_ID work too.)
Outputs in the workdir: config.json, train.jsonl, val.jsonl, checkpoints/,
best/, plots/*.png, samples/*.png.
"""
import pathlib
import sys

from absl import app, flags
from absl import logging as absl_logging
from ml_collections import config_flags

REPO = pathlib.Path(__file__).resolve().parent

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file(
    "config", str(REPO / "configs" / "synthetic_tiny.py"),
    "Config file (a get_config() module in configs/); override fields with --config.<field>=value.",
    lock_config=True)
flags.DEFINE_string("workdir", None, "Run directory (checkpoints, logs, plots); default runs/<config name>.")
flags.DEFINE_bool("plots_only", False, "Only redraw the plots of an existing --workdir, then exit.")
flags.DEFINE_string("coordinator_address", None,
                    "Multi-process run: host:port of process 0's coordinator (= --config.distributed.coordinator_address).")
flags.DEFINE_integer("num_processes", None, "Multi-process run: number of processes (= --config.distributed.num_processes).")
flags.DEFINE_integer("process_id", None, "Multi-process run: this process's id, 0..num_processes-1 "
                     "(= --config.distributed.process_id).")
flags.DEFINE_bool("distributed", None, "Join a multi-process run; with no address JAX auto-detects the cluster "
                  "(SLURM, Cloud TPU, Open MPI, ...) (= --config.distributed.enabled).")


def _apply_distributed_flags(config) -> None:
    d = config.distributed
    if FLAGS.coordinator_address is not None:
        d.coordinator_address = FLAGS.coordinator_address
    if FLAGS.num_processes is not None:
        d.num_processes = FLAGS.num_processes
    if FLAGS.process_id is not None:
        d.process_id = FLAGS.process_id
    if FLAGS.distributed is not None:
        d.enabled = FLAGS.distributed
    elif any(f is not None for f in (FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)):
        d.enabled = True


def _default_workdir() -> str:
    name = pathlib.Path(config_flags.get_config_filename(FLAGS["config"])).stem
    return str(pathlib.Path("runs") / name)


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not FLAGS["verbosity"].present:          # orbax/jax INFO chatter only with -v 0
        absl_logging.set_verbosity(absl_logging.WARNING)
    workdir = FLAGS.workdir or _default_workdir()
    if FLAGS.plots_only:
        from prjax.train import make_plots
        if not pathlib.Path(workdir).is_dir():
            sys.exit(f"--plots_only: no run directory {workdir}")
        paths = make_plots(workdir)
        for p in paths:
            print(f"wrote {p}")
        if not paths:
            sys.exit(f"--plots_only: no train.jsonl / val.jsonl in {workdir}")
        return

    import logging
    import jax
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)  # "no TPU" notices
    import prjax
    prjax.enable_compilation_cache()

    from prjax import checkpoint, train
    _apply_distributed_flags(FLAGS.config)
    try:
        # before anything touches a device: joins the multi-process run when asked
        train.maybe_initialize_distributed(FLAGS.config)
        train.train_and_evaluate(FLAGS.config, workdir)
    except (train.ConfigError, checkpoint.IncompatibleCheckpointError, train.NonFiniteLossError) as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    app.run(main)
