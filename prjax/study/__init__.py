"""The ablation study of PR-Net on the embedded synthetic data, written up as STUDY.md.

    python -m prjax.study                      # full study: 10 trained variants x 3 seeds + baselines
    python -m prjax.study --quick              # CI-size smoke run (1 seed, a few steps, tiny images),
                                               # report in study_out/quick/STUDY.md
    python -m prjax.study --variants full,UA,regression --seeds 0,1
    python -m prjax.study --out study_out --report STUDY.md

What it does (paper sec. 4.3, table "Ablation study on our design choices"):

1. Trains every variant - the full model (UR planes, D=8, guided filter,
   confidence-weighted residual loss), the plane setups UA / DR / DA, D = 4 / 16
   / 32, no guided filter, no confidence, and the direct-regression baseline -
   with the same budget (``configs/study.py``) and the same seeds, each run by
   :func:`prjax.train.train_and_evaluate` in its own work directory
   ``<out>/runs/<variant>/seed<k>``.
2. Scores the *final* weights of every run (``which="latest"``, no selection on
   validation) with :func:`prjax.evaluate.evaluate` on one common held-out set:
   the synthetic val split of data seed ``eval_seed``, whose sparse samples are
   seeded by image index - so every variant and seed sees the same images and
   the same sparse points. The learning-free baselines (classical IP-Basic-style
   fill, nearest neighbour, mean sparse depth) are scored on the same set.
3. Aggregates over seeds (mean, sample std, min-max), compares each of the
   paper's claimed directions with the measured difference and its spread, and
   draws the plots and sample pictures.
4. Evaluates the first seed's full model and regression baseline, next to the
   classical fill, on the real frames in ``../shared/realdata`` (NYU h5 frames;
   KITTI selected-validation frames whose LiDAR input is SIMULATED).
5. Writes STUDY.md (``--report``) and its images in a folder beside it
   (``<report dir>/study/``), and the raw numbers in ``<out>/study.json``.

Re-running with the same ``--out`` reuses finished runs (``result.json`` with the
same config) and resumes unfinished ones from their checkpoints; ``--fresh``
retrains everything. Checkpoints (~300 MB per run) are deleted after scoring,
except those of the first seed's full model and regression baseline (needed for
the real-frame section and the pictures); ``--keep_checkpoints`` keeps all.

Where things are (a package, one file per job): :mod:`prjax.study.variants` (the variants and the
paper's claims), :mod:`prjax.study.configs` (the budget, ``--quick``, each run's config),
:mod:`prjax.study.runs` (one run trained and scored, the baselines), :mod:`prjax.study.aggregate`
(over seeds, the claims checked), :mod:`prjax.study.plots` (plots and sample panels),
:mod:`prjax.study.real` (the real frames), :mod:`prjax.study.report` (STUDY.md) and
:mod:`prjax.study.run` (:func:`run_study`, the whole study). The command line is
:mod:`prjax.tools.study`.
"""

from prjax.study.aggregate import SPREAD_NAME, compare, rank_of_full, summarize
from prjax.study.configs import DEFAULT_REALDATA, REPO, apply_quick, eval_config, load_study_config, variant_config
from prjax.study.plots import plot_rmse, plot_training_curves, save_baseline_panel, save_sample_panel
from prjax.study.real import evaluate_real, real_data_sets
from prjax.study.report import (comparison_lines, direction_sentences, real_lines, real_verdict, results_table,
                                settings_lines, write_report)
from prjax.study.run import IMAGE_DIR_NAME, output_paths, run_study
from prjax.study.runs import QUICK_XLA_FLAGS, fast_compile_flags, run_baselines, run_variant_seed
from prjax.study.variants import (BASELINE_KEYS, CLAIMS, TRAINED_KEYS, VARIANT_BY_KEY, VARIANTS, Claim, Variant,
                                  parse_seeds, parse_variants)

__all__ = [
    "BASELINE_KEYS", "CLAIMS", "DEFAULT_REALDATA", "IMAGE_DIR_NAME", "QUICK_XLA_FLAGS", "REPO", "SPREAD_NAME",
    "TRAINED_KEYS", "VARIANTS", "VARIANT_BY_KEY", "Claim", "Variant", "apply_quick", "compare", "comparison_lines",
    "direction_sentences", "eval_config", "evaluate_real", "fast_compile_flags", "load_study_config",
    "output_paths", "parse_seeds", "parse_variants", "plot_rmse", "plot_training_curves", "rank_of_full",
    "real_data_sets", "real_lines", "real_verdict", "results_table", "run_baselines", "run_study",
    "run_variant_seed", "save_baseline_panel", "save_sample_panel", "settings_lines", "summarize",
    "variant_config", "write_report",
]
