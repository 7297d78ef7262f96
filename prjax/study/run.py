"""The whole study, as ``python -m prjax.study`` runs it (:func:`run_study`): train and score every variant
and seed, aggregate, plot, evaluate on the real frames, write STUDY.md and ``study.json``."""
from __future__ import annotations

import json
import os
import pathlib
import time

import numpy as np

from prjax import checkpoint as ckpt_lib
from prjax import evaluate as ev
from prjax.config import config_to_dict
from prjax.errors import Interrupted, RunsFailedError, UsageError
from prjax.paths import absolute
from prjax.study.aggregate import compare, summarize
from prjax.study.configs import REPO, SOURCE_TREE, apply_quick, eval_config, load_study_config
from prjax.study.plots import plot_rmse, plot_training_curves, save_baseline_panel, save_sample_panel
from prjax.study.real import evaluate_real, real_data_sets
from prjax.study.report import settings_lines, write_report
from prjax.study.runs import fast_compile_flags, run_baselines, run_variant_seed
from prjax.study.variants import VARIANT_BY_KEY, parse_seeds, parse_variants
from prjax.train import fmt_time

__all__ = ["IMAGE_DIR_NAME", "output_paths", "run_study"]

IMAGE_DIR_NAME = "study"


def say(*a) -> None:
    print(*a, flush=True)


def output_paths(out: str | None, report: str | None, *, quick: bool) -> tuple[pathlib.Path, pathlib.Path]:
    """The artefact folder and the report path; a --quick run defaults to its own folder and report, and so does
    a regular install (no repository whose STUDY.md to replace)."""
    out_p = absolute(out or ("study_out/quick" if quick else "study_out"))
    report_p = absolute(report) if report else (out_p / "STUDY.md" if quick or not SOURCE_TREE else REPO / "STUDY.md")
    return out_p, report_p


def run_study(args, command: str) -> int:
    """The whole study (see :mod:`prjax.study`) with the options of ``python -m prjax.study``
    (:mod:`prjax.tools.study`): train, score, aggregate, plot, write the report.

    Every option is checked before the first run. A study in which a run failed writes its report to
    ``<out>/failed/`` (never over ``--report``, which may be a good study) and raises :class:`RunsFailedError`;
    SIGINT / SIGTERM stop it after the current training step (:class:`Interrupted`, 130 / 143): rerunning the
    same command reuses the finished runs and resumes the stopped one from its checkpoint."""
    t_start = time.time()
    keys = parse_variants(args.variants)
    if args.real_max_images < 0:
        raise UsageError(f"--real_max_images must be >= 0 (0 = all frames), got {args.real_max_images}")
    base, settings, seeds = _budget(args)
    out, report = output_paths(args.out, args.report, quick=args.quick)
    _check_writable(out, report)
    out.mkdir(parents=True, exist_ok=True)

    trained = [k for k in keys if VARIANT_BY_KEY[k].trained]
    untrained = [k for k in keys if not VARIANT_BY_KEY[k].trained]
    results = _train_and_score(keys, trained, untrained, seeds, base, settings, out, report, args, t_start)
    failures = [r for recs in results.values() for r in recs if "error" in r]
    if failures:      # a report of failed runs never replaces the one at --report
        report = out / "failed" / report.name
    img_dir = report.parent / IMAGE_DIR_NAME
    img_dir.mkdir(parents=True, exist_ok=True)

    def rel(p):
        return os.path.relpath(p, report.parent)

    summary = summarize(results)
    comparisons = compare(summary)
    images = _plots(summary, results, trained, img_dir, rel)
    cks = _first_seed_networks(results, seeds)
    images.update(_sample_pictures(cks, keys, base, settings, img_dir, rel))
    real, real_note = _real_frames(args, base, cks, out, img_dir, rel)

    wall = time.time() - t_start
    ok_runs = [r for k in trained for r in results[k] if "error" not in r and "seconds" in r]
    path = write_report(report, summary=summary, comparisons=comparisons,
                        settings_text=settings_lines(base, settings, seeds, keys, args.quick), command=command,
                        wall_seconds=wall, images=images, real=real, real_note=real_note, failures=failures,
                        quick=args.quick, run_seconds=[r["seconds"] for r in ok_runs],
                        train_size=f"{base.data.width}x{base.data.height}")
    (out / "study.json").write_text(json.dumps(
        {"command": command, "wall_seconds": wall, "summary": summary, "comparisons": comparisons,
         "results": results, "real": real, "real_note": real_note, "images": images,
         "base_config": config_to_dict(base), "settings": settings.to_dict()}, indent=2, default=ev.json_default))
    if failures:
        first = failures[0]
        raise RunsFailedError(
            f"{len(failures)} of {len(trained) * len(seeds)} study runs failed (first: {first['variant']} seed "
            f"{first['seed']}: {first['error']}; its trace is in {first['workdir']}/result.json); their report is "
            f"{path}, {output_paths(args.out, args.report, quick=args.quick)[1]} was not replaced. Fix the cause "
            "and run the same command: finished runs are reused")
    say(f"[study] wrote {path} and {out / 'study.json'} in {fmt_time(wall)}")
    return 0


def _check_writable(out: pathlib.Path, report: pathlib.Path) -> None:
    """Refuse, before any run, an --out that is a file and a --report that is a folder."""
    for p in [out, *out.parents]:
        if p.exists() and not p.is_dir():
            raise UsageError(f"--out {out}: {p} is a file, not a folder")
    if report.is_dir():
        raise UsageError(f"--report {report} is a folder; give the path of the report file (e.g. {report}/STUDY.md)")


def _budget(args):
    """(base config, study settings, seeds) of configs/study.py with --quick, --seeds and --steps applied."""
    base, settings = load_study_config()
    if args.quick:
        base, settings = apply_quick(base, settings)
        if not args.optimized_compile and fast_compile_flags():
            print(f"[study] --quick: XLA_FLAGS={os.environ['XLA_FLAGS']!r} (fast compilation)", flush=True)
    seeds = parse_seeds(args.seeds, settings.seeds)
    settings.seeds = tuple(seeds)
    if args.steps < 0:
        raise UsageError(f"--steps must be >= 0 (0 = configs/study.py's {_steps(base)}), got {args.steps}")
    if args.steps:   # keep the schedule's shape: the epochs stay, each gets steps / num_epochs batches
        base.data.train_size = max(1, int(args.steps) // int(base.num_epochs)) * int(base.batch_size)
        if _steps(base) != args.steps:
            say(f"[study] --steps {args.steps}: {_steps(base)} steps per run (whole epochs: {base.num_epochs} "
                f"epochs of {_steps(base) // int(base.num_epochs)} steps)")
    return base, settings, seeds


def _steps(base) -> int:
    return int(base.num_epochs) * (int(base.data.train_size) // int(base.batch_size))


def _train_and_score(keys, trained, untrained, seeds, base, settings, out, report, args, t_start) -> dict:
    """{variant: [result record per seed]}: every trained (variant, seed), then the learning-free baselines."""
    keepers = {("full", seeds[0]), ("regression", seeds[0])}
    jobs = [(k, s) for s in seeds for k in trained]      # seeds outer: every variant has a result early
    say(f"[study] {len(jobs)} training runs ({len(trained)} variants x {len(seeds)} seeds) + "
        f"{len(untrained)} baselines; out {out}; report {report}")
    results: dict[str, list] = {k: [] for k in keys}
    done_seconds = []
    for i, (k, s) in enumerate(jobs):
        t0 = time.time()
        say(f"[study] run {i + 1}/{len(jobs)}: {k} seed {s}")
        try:
            rec = run_variant_seed(VARIANT_BY_KEY[k], s, base, settings, out, fresh=args.fresh,
                                   keep_checkpoint=args.keep_checkpoints or (k, s) in keepers, say=say)
        except Interrupted as e:
            raise Interrupted(f"study stopped in run {i + 1}/{len(jobs)} ({k} seed {s}), {i} finished: {e} "
                              "The finished runs are reused.", exit_code=e.exit_code) from None
        results[k].append(rec)
        done_seconds.append(time.time() - t0)
        eta = np.mean(done_seconds) * (len(jobs) - i - 1)
        msg = f"rmse {rec['metrics']['rmse']:.4f}" if "metrics" in rec else "failed"
        say(f"[study] run {i + 1}/{len(jobs)} {k} seed {s}: {msg} in {fmt_time(done_seconds[-1])}; "
            f"elapsed {fmt_time(time.time() - t_start)}, ETA {fmt_time(eta)}")
    if untrained:
        for k, rec in run_baselines(untrained, base, settings, out).items():
            results[k].append(rec)
    return results


def _plots(summary, results, trained, img_dir: pathlib.Path, rel) -> dict[str, str]:
    """The RMSE plot and the training curves -> {image key: path relative to the report}."""
    images: dict[str, str] = {}
    try:
        images["rmse"] = rel(plot_rmse(summary, img_dir / "rmse_per_variant.png"))
    except Exception as e:  # noqa: BLE001
        say(f"[study] RMSE plot failed: {e}")
    run_dirs = {k: [r["workdir"] for r in results[k] if "workdir" in r] for k in trained}
    if any(run_dirs.values()):
        try:
            images["curves"] = rel(plot_training_curves(run_dirs, img_dir / "training_curves.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] training-curve plot failed: {e}")
    return images


def _first_seed_networks(results, seeds) -> dict:
    """The first seed's full model and regression baseline that trained: {key: Checkpoint}."""
    cks = {}
    for k in ("full", "regression"):
        rec = next((r for r in results.get(k, []) if r.get("seed") == seeds[0] and "error" not in r), None)
        if rec is not None:
            try:
                cks[k] = ckpt_lib.load_checkpoint(rec["workdir"], None, "latest")
            except Exception as e:  # noqa: BLE001
                say(f"[study] cannot load {k} seed {seeds[0]}: {e}")
    return cks


def _sample_pictures(cks, keys, base, settings, img_dir: pathlib.Path, rel) -> dict[str, str]:
    """Prediction panels of the first held-out image: the networks of ``cks`` and the classical fill."""
    images: dict[str, str] = {}
    frame = ev.make_eval_dataset(eval_config(base, settings)).get(0)
    sample_names = {"full": "sample_PR-Net_full_model", "regression": "sample_direct_regression"}
    for k, ck in cks.items():
        try:
            images[sample_names[k]] = rel(save_sample_panel(ck, frame, img_dir / f"sample_{k}.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] sample picture {k} failed: {e}")
    if "classical" in keys:
        try:
            images["sample_classical_fill"] = rel(save_baseline_panel(frame, img_dir / "sample_classical.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] sample picture classical failed: {e}")
    return images


def _real_frames(args, base, cks, out: pathlib.Path, img_dir: pathlib.Path, rel):
    """(rows of the real-frame section, or None with a note saying why it was skipped)."""
    realroot = absolute(args.realdata)
    if args.no_real:
        return None, "Skipped (`--no_real`)."
    if not realroot.is_dir():
        return None, (f"Skipped: the real frames folder `{realroot}` is absent (set `--realdata` or "
                      "`PRJAX_REALDATA`).")
    if not cks:
        return None, "Skipped: neither the full model nor the regression baseline was run (see `--variants`)."
    sets = real_data_sets(realroot, (int(base.data.height), int(base.data.width)),
                          base.data.num_sparse / (base.data.height * base.data.width))
    if not sets:
        return None, f"Skipped: no NYU val/ or KITTI depth_selection/ folder under `{realroot}`."
    say(f"[study] real frames: {', '.join(s['key'] for s in sets)}")
    real = evaluate_real(sets, base, cks.get("full"), cks.get("regression"), out, img_dir,
                         max_images=args.real_max_images, say=say)
    for s in real:
        if s.get("picture"):
            s["picture_rel"] = rel(s["picture"])
    return real, None
