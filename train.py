"""Train PR-Net.

    python train.py                                        # tiny synthetic run (a few minutes on CPU)
    python train.py --config configs/synthetic.py          # NYU-sized synthetic data
    python train.py --config configs/nyu.py --config.data.path /data/nyudepthv2
    python train.py --config configs/kitti.py --config.data.path /data/kitti --workdir runs/kitti
    python train.py --config.batch_size=8 --config.max_steps=100     # any field can be overridden
    python train.py --workdir runs/synthetic_tiny --plots_only       # redraw the plots of a run

Re-running with the same --workdir resumes from its latest checkpoint.
Outputs in the workdir: config.json, train.jsonl, val.jsonl, checkpoints/,
best/, plots/*.png, samples/*.png.
"""
import os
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
    # Compiling the full network takes tens of seconds on CPU; keep the result across runs.
    jax.config.update("jax_compilation_cache_dir",
                      os.environ.get("PRJAX_JAX_CACHE", str(REPO / ".jax_cache")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    from prjax import checkpoint, train
    try:
        train.train_and_evaluate(FLAGS.config, workdir)
    except (train.ConfigError, checkpoint.IncompatibleCheckpointError, train.NonFiniteLossError) as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    app.run(main)
