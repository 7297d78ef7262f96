"""The ablation study, written up as STUDY.md (``python -m prjax.study`` / ``prjax-study``).

    python -m prjax.study                      # full study: 10 trained variants x 3 seeds + baselines
    python -m prjax.study --quick              # CI-size smoke run, report in study_out/quick/STUDY.md
    python -m prjax.study --variants full,UA,regression --seeds 0,1

What it does: :mod:`prjax.study`.
"""
from __future__ import annotations

import shlex
import sys
from typing import Sequence

from prjax import cli
from prjax.errors import UsageError
from prjax.study import DEFAULT_REALDATA, VARIANTS, run_study


def build_parser():
    p = cli.parser("python -m prjax.study", "The ablation study of PR-Net on the embedded synthetic data, "
                   "written up as STUDY.md.")
    p.add_argument("--quick", action="store_true", help="CI-size smoke run: 1 seed, 3 steps, 48x32 images")
    p.add_argument("--variants", default="all",
                   help=f"comma-separated subset of {','.join(v.key for v in VARIANTS)}")
    p.add_argument("--seeds", default=None, help="comma-separated seeds (default 0,1,2; --quick: 0)")
    p.add_argument("--steps", type=int, default=0,
                   help="training steps per run (default: configs/study.py's; rounded to whole epochs)")
    p.add_argument("--out", type=cli.path, default=None,
                   help="artefact folder (run work directories, study.json); default study_out, "
                        "--quick: study_out/quick (so a smoke run never replaces the runs of a full one)")
    p.add_argument("--report", type=cli.path, default=None,
                   help="path of the report, its images go to a 'study/' folder beside it; default "
                        "STUDY.md in the repository, --quick: <out>/STUDY.md (the committed report stays)")
    p.add_argument("--realdata", type=cli.path, default=DEFAULT_REALDATA, help="folder of the real frames")
    p.add_argument("--no_real", action="store_true", help="skip the real-frame section")
    p.add_argument("--real_max_images", type=int, default=0, help="real frames per set (0 = all)")
    p.add_argument("--optimized_compile", action="store_true",
                   help="--quick: compile with XLA's normal optimisation (default there: fast compilation)")
    p.add_argument("--fresh", action="store_true", help="retrain every run even if a finished one is in --out")
    p.add_argument("--keep_checkpoints", action="store_true",
                   help="keep every run's checkpoints (default: only the first seed's full and regression)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    command = shlex.join(["python", "-m", "prjax.study"] + argv)

    def body(args, overrides):
        if overrides:
            raise UsageError(f"the study takes no --config.* overrides (got {overrides[0]}); its budget is "
                             "configs/study.py")
        return run_study(args, command)

    return cli.run(body, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
