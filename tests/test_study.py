"""prjax.study: aggregation, comparisons and report on fake results (fast); the --quick study end to end (slow)."""
import json
import math
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

from prjax import study
from prjax.config import config_to_dict

REPO = pathlib.Path(__file__).resolve().parents[1]


def _fake_results(seeds=(0, 1, 2), failed=()):
    """RMSE per variant: paper-like order, small seed noise; classical far worse."""
    noise = (-0.004, 0.001, 0.003)
    base = {"full": 0.30, "UA": 0.33, "DR": 0.29, "DA": 0.34, "D4": 0.31, "D16": 0.30, "D32": 0.30,
            "no_gf": 0.305, "no_conf": 0.36, "regression": 0.40}
    out = {}
    for j, (k, m) in enumerate(base.items()):
        recs = []
        for i, s in enumerate(seeds):
            if (k, s) in failed:
                recs.append({"variant": k, "seed": s, "error": "NonFiniteLossError: boom"})
                continue
            r = m + noise[(i + j) % len(noise)]
            recs.append({"variant": k, "seed": s, "workdir": f"/nonexistent/{k}/{s}", "train_seconds": 100.0,
                         "seconds": 120.0,
                         "metrics": {"rmse": r, "mae": r / 2, "rel": r / 5, "delta1": 0.9, "irmse": 0.1}})
        out[k] = recs
    for k, r in (("linear", 0.45), ("classical", 0.50), ("nearest", 0.60), ("mean_sparse", 1.1)):
        out[k] = [{"variant": k, "seed": None, "metrics": {"rmse": r, "mae": r / 2, "rel": 0.2, "delta1": 0.5}}]
    return out


def test_parse_variants_and_seeds():
    assert study.parse_variants("all") == [v.key for v in study.VARIANTS]
    assert study.parse_variants("regression,full") == ["full", "regression"]   # table order
    with pytest.raises(ValueError, match="unknown variant"):
        study.parse_variants("full,UB")
    assert study.parse_seeds("3,1", (0,)) == [3, 1]
    assert study.parse_seeds(None, (0, 1, 2)) == [0, 1, 2]
    with pytest.raises(ValueError):
        study.parse_seeds("1,1", (0,))


def test_a_quick_run_does_not_overwrite_the_full_study(tmp_path):
    out, report = study.output_paths(None, None, quick=False)
    assert report == study.REPO / "STUDY.md" and out.name == "study_out"
    qout, qreport = study.output_paths(None, None, quick=True)
    assert qout != out and qreport != report and qreport.parent == qout
    assert study.output_paths(str(tmp_path), str(tmp_path / "R.md"), quick=True) == (tmp_path, tmp_path / "R.md")


def test_every_ablation_row_of_the_paper_is_a_variant():
    paper = {"UA": 0.113, "DR": 0.114, "DA": 0.117, "D4": 0.111, "D16": 0.105, "D32": 0.106,
             "no_gf": 0.105, "no_conf": 0.122, "full": 0.104}
    for k, v in paper.items():
        assert study.VARIANT_BY_KEY[k].paper_rmse == v
    assert len([v for v in study.VARIANTS if v.trained]) == 10


def test_variant_config_changes_one_field():
    base, settings = study.load_study_config()
    full = study.variant_config(base, study.VARIANT_BY_KEY["full"], 1)
    assert full.seed == 1 and full.model.plane_setup == "UR" and full.model.num_planes == 8
    assert full.model.guided_filter and full.loss.use_confidence and full.model.name == "prnet"
    for key, field, value in (("UA", "model.plane_setup", "UA"), ("D32", "model.num_planes", 32),
                              ("no_gf", "model.guided_filter", False), ("no_conf", "loss.use_confidence", False),
                              ("regression", "model.name", "regression")):
        c = study.variant_config(base, study.VARIANT_BY_KEY[key], 1)
        a, b = config_to_dict(full), config_to_dict(c)
        sec, name = field.split(".")
        assert b[sec][name] == value
        b[sec][name] = a[sec][name]
        assert a == b, key                     # nothing else differs
    assert base.model.plane_setup == "UR"       # base untouched
    e1 = study.eval_config(base, settings)
    e2 = study.eval_config(study.variant_config(base, study.VARIANT_BY_KEY["D4"], 2), settings)
    assert config_to_dict(e1)["data"] == config_to_dict(e2)["data"] and e1.seed == e2.seed


def test_summarize_and_compare():
    res = _fake_results(failed={("DA", 2)})
    s = study.summarize(res)
    assert s["full"]["n"] == 3 and s["DA"]["n"] == 2 and s["DA"]["failed"] == 1
    vals = [r["metrics"]["rmse"] for r in res["full"]]
    assert math.isclose(s["full"]["mean"], np.mean(vals))
    assert math.isclose(s["full"]["std"], np.std(vals, ddof=1))
    assert s["full"]["min"] == min(vals) and s["full"]["max"] == max(vals)
    assert s["classical"]["std"] == 0.0 and not s["classical"]["trained"]
    rows = {(r["better"], r["worse"]): r for r in study.compare(s)}
    ua = rows[("full", "UA")]
    assert ua["holds"] and ua["significant"] and ua["verdict"] == "holds"
    assert math.isclose(ua["paper_delta"], 0.009)
    assert math.isclose(ua["delta"], s["UA"]["mean"] - s["full"]["mean"])
    assert ua["seeds_paired"] == 3
    dr = rows[("full", "DR")]                    # fake DR is better than UR: reversed
    assert not dr["holds"] and dr["verdict"].startswith("does not hold")
    d16 = rows[("full", "D16")]                  # equal means: within the spread
    assert "within the spread" in d16["verdict"]
    cl = rows[("full", "classical")]
    assert cl["holds"] and cl["seeds_paired"] == 3 and cl["seeds_agree"] == 3 and cl["paper_delta"] is None
    assert rows[("DR", "DA")]["seeds_paired"] == 2
    assert study.rank_of_full(s)[1] == 9


def test_compare_single_seed_has_no_spread():
    s = study.summarize(_fake_results(seeds=(0,)))
    rows = study.compare(s)
    assert rows and all(r["spread"] is None and "single seed" in r["verdict"] for r in rows)


def test_report_from_fake_results(tmp_path):
    res = _fake_results()
    s = study.summarize(res)
    rows = study.compare(s)
    base, settings = study.load_study_config()
    img = tmp_path / "study"
    p1 = study.plot_rmse(s, img / "rmse_per_variant.png")
    assert p1.is_file() and p1.stat().st_size > 1000
    real = [{"key": "kitti", "title": "KITTI", "units": "kitti", "num_images": 3, "path": "/x",
             "methods": {"prnet": {"label": "PR-Net (step 4)", "aggregate": {"rmse": 5000.0},
                                   "aggregate_si": {"rmse": 5.0}},
                         "classical": {"label": "classical fill", "aggregate": {"rmse": 2000.0},
                                       "aggregate_si": {"rmse": 2.0}}}}]
    report = study.write_report(
        tmp_path / "STUDY.md", summary=s, comparisons=rows,
        settings_text=study.settings_lines(base, settings, [0, 1, 2], [v.key for v in study.VARIANTS], False),
        command="python -m prjax.study", wall_seconds=3725.0, images={"rmse": "study/rmse_per_variant.png"},
        real=real, real_note=None, run_seconds=[100.0, 200.0])
    text = report.read_text()
    _check_report_structure(text, tmp_path, [v.key for v in study.VARIANTS], real_expected=True)
    assert "1h02m05s" in text
    assert "the 2 trained runs took 5m00s in total (mean 2m30s per run" in text
    assert "0.104" in text and "0.122" in text           # the paper's numbers are in the table
    assert "worse than the classical fill" in text and "SIMULATED" in text
    assert "UR planes better than UA" in text


def test_report_real_section_skipped_with_a_note(tmp_path):
    s = study.summarize(_fake_results(seeds=(0,)))
    report = study.write_report(tmp_path / "S.md", summary=s, comparisons=study.compare(s), settings_text=[],
                                command="c", wall_seconds=1.0, images={}, real=None,
                                real_note="Skipped: the real frames folder `/x` is absent.")
    assert "Skipped: the real frames folder" in report.read_text()


def _table_rows(text: str, header_start: str) -> list[str]:
    lines = text.splitlines()
    i = next(k for k, l in enumerate(lines) if l.startswith(header_start))
    rows = []
    for l in lines[i + 2:]:
        if not l.startswith("|"):
            break
        rows.append(l)
    return rows


def _check_report_structure(text: str, root: pathlib.Path, variant_keys, real_expected: bool):
    for section in ("# PR-Net ablation study", "## Setup", "## Results",
                    "## Which of the paper's directions hold on this data", "## Plots", "## Sample predictions",
                    "## Real frames", "## Reproduce"):
        assert section in text, section
    assert "- command: `" in text and "- wall time of this invocation: " in text
    rows = _table_rows(text, "| variant |")
    labels = [r.split("|")[1].strip() for r in rows]
    assert labels == [study.VARIANT_BY_KEY[k].label for k in variant_keys]
    assert _table_rows(text, "| paper's direction |")
    for m in re.finditer(r"!\[[^\]]*\]\(([^)]+)\)", text):
        assert (root / m.group(1)).is_file(), m.group(1)
    if real_expected:
        assert "classical fill" in text.split("## Real frames")[1]


def _run_study(argv, cwd):
    """``python -m prjax.study ARGV`` in a fresh process (so --quick can set its fast-compile XLA flags)."""
    proc = subprocess.run([sys.executable, "-m", "prjax.study", *argv], cwd=cwd, capture_output=True,
                          text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


# The CI-size run trains a subset that still covers each kind of variant (the full model, a plane
# setup, the regression baseline) and the learning-free baselines: every trained variant costs
# about three network compiles, so all ten would not fit CI's time.
QUICK_VARIANTS = ("full", "DA", "regression", "linear", "classical", "nearest", "mean_sparse")


@pytest.mark.slow(reason="trains the study's variants")
def test_quick_study_end_to_end(tmp_path, realdata_or_none):
    """``python -m prjax.study --quick``: variants trained a few steps, scored, reported; run from a
    temporary working directory with relative paths only."""
    out, report = tmp_path / "out", tmp_path / "STUDY.md"
    argv = ["--quick", "--out", "out", "--report", "STUDY.md", "--variants", ",".join(QUICK_VARIANTS)]
    if realdata_or_none is None:
        argv.append("--no_real")
    else:
        argv += ["--realdata", os.path.relpath(realdata_or_none, tmp_path), "--real_max_images", "1"]
    log = _run_study(argv, cwd=tmp_path)
    assert "fast compilation" in log
    text = report.read_text()
    _check_report_structure(text, tmp_path, list(QUICK_VARIANTS), real_expected=realdata_or_none is not None)
    assert "--quick smoke run" in text
    for name in ("rmse_per_variant.png", "training_curves.png", "sample_full.png", "sample_regression.png",
                 "sample_classical.png"):
        p = tmp_path / "study" / name
        assert p.is_file() and p.stat().st_size > 500, name
    total = sum(p.stat().st_size for p in (tmp_path / "study").glob("*.png"))
    assert total < 1_000_000
    data = json.loads((out / "study.json").read_text())
    assert set(data["summary"]) == set(QUICK_VARIANTS)
    trained = [k for k in QUICK_VARIANTS if k in study.TRAINED_KEYS]
    assert all(data["summary"][k]["n"] == 1 for k in trained), data["summary"]
    # every trained run was scored on the same held-out images
    names = set()
    for k in trained:
        m = json.loads((out / "runs" / k / "seed0" / "eval_common" / "metrics.json").read_text())
        names.add(tuple(r["name"] for r in m["methods"][next(iter(m["methods"]))]["per_image"]))
    assert len(names) == 1 and len(next(iter(names))) == 4
    # only the first seed's full and regression runs keep their checkpoints
    assert (out / "runs" / "full" / "seed0" / "checkpoints").is_dir()
    assert not (out / "runs" / "DA" / "seed0" / "checkpoints").exists()
    # a second call reuses the finished runs (no training) and rewrites the report for the subset
    log = _run_study(["--quick", "--out", str(out), "--report", str(report),
                      "--variants", "full,DA,classical", "--no_real"], cwd=REPO)
    assert "full seed 0: reusing" in log and "DA seed 0: reusing" in log and "prjax train:" not in log
    _check_report_structure(report.read_text(), tmp_path, ["full", "DA", "classical"], real_expected=False)


@pytest.fixture
def realdata_or_none():
    from conftest import REALDATA  # noqa: PLC0415
    return REALDATA if REALDATA.is_dir() else None


# ------------------------------------------------------------------ bad options, failed runs, a stop (issue 53)
def _study_main(argv, capsys):
    from conftest import call_main  # noqa: PLC0415
    from prjax.tools.study import main  # noqa: PLC0415
    return call_main(main, argv, capsys)


@pytest.mark.parametrize("bad", [["--seeds", "-1"], ["--seeds", ""], ["--steps", "-5"],
                                 ["--real_max_images", "-1"], ["--variants", ""], ["--variants", ","],
                                 ["--out", "a_file"], ["--report", "a_folder"]])
def test_bad_study_options_are_refused_before_any_run(bad, tmp_path, capsys, monkeypatch):
    """Issue 53, item 1: each bad value is one line and exit 2 before the first run; nothing is written."""
    (tmp_path / "a_file").write_text("mine")
    (tmp_path / "a_folder").mkdir()
    monkeypatch.chdir(tmp_path)

    def no_run(*a, **k):
        raise AssertionError("a run started")

    monkeypatch.setattr("prjax.study.run.run_variant_seed", no_run)
    monkeypatch.setattr("prjax.study.run.run_baselines", no_run)
    argv = ["--out", "out", "--report", "R.md", "--no_real", "--variants", "full", *bad]
    code, _, err = _study_main(argv, capsys)
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "a_folder"]
    assert (tmp_path / "a_file").read_text() == "mine"


def test_failed_runs_never_replace_the_report(tmp_path, capsys, monkeypatch):
    """Issue 53, item 1: runs that fail leave --report and its pictures as they were, write their own report
    under <out>/failed/, and the command exits 2 naming the first failure."""
    report, png = tmp_path / "STUDY.md", tmp_path / "study" / "rmse_per_variant.png"
    png.parent.mkdir()
    report.write_text("a good study")
    png.write_bytes(b"a good plot")
    calls = []

    def failing(cfg, workdir):
        calls.append(workdir)
        raise ValueError("expected non-negative integer")

    monkeypatch.setattr("prjax.train.train_and_evaluate", failing)
    out = tmp_path / "out"
    code, _, err = _study_main(["--variants", "full,DA", "--seeds", "0", "--out", out, "--report", report,
                                "--no_real"], capsys)
    assert code == 2 and len(calls) == 2
    assert err.startswith("error: 2 of 2 study runs failed") and err.count("\n") == 1, err
    assert "ValueError: expected non-negative integer" in err and str(report) in err
    assert report.read_text() == "a good study" and png.read_bytes() == b"a good plot"
    assert "- DA seed 0: `ValueError: expected non-negative integer`" in (out / "failed" / "STUDY.md").read_text()
    assert (out / "study.json").is_file()


def test_a_stop_ends_the_study(tmp_path, capsys, monkeypatch):
    """Issue 53, item 2: SIGINT / SIGTERM in a run (the training's Interrupted) stops the whole study with the
    training's exit status and one line, the stopped run is not recorded as failed (a rerun resumes it)."""
    from prjax.errors import Interrupted  # noqa: PLC0415
    calls = []

    def stopped(cfg, workdir):
        calls.append(workdir)
        raise Interrupted("SIGTERM at step 1/4: stopped after a finished step; no checkpoint yet. Run the same "
                          "command to resume.", exit_code=143)

    monkeypatch.setattr("prjax.train.train_and_evaluate", stopped)
    out = tmp_path / "out"
    code, _, err = _study_main(["--variants", "full,DA", "--seeds", "0", "--out", out, "--report",
                                tmp_path / "R.md", "--no_real"], capsys)
    assert code == 143 and len(calls) == 1
    assert err.startswith("error: study stopped in run 1/2 (full seed 0), 0 finished: SIGTERM at step 1/4")
    assert err.count("\n") == 1, err
    assert not (out / "runs" / "full" / "seed0" / "result.json").exists()
    assert not (tmp_path / "R.md").exists()


@pytest.mark.slow(reason="trains a --quick study run, stops the next one with SIGTERM, resumes")
def test_sigterm_stops_the_study_and_a_rerun_reuses_the_finished_runs(tmp_path):
    """Issue 53, item 2, with a real signal: SIGTERM during the second run ends the study (143, one line);
    the same command then reuses the first run and finishes."""
    import signal  # noqa: PLC0415
    argv = [sys.executable, "-m", "prjax.study", "--quick", "--variants", "full,DA", "--no_real", "--out", "out",
            "--report", "R.md"]
    proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("[study] run 2/2: DA"):
            proc.send_signal(signal.SIGTERM)
            break
    rest, err = proc.communicate(timeout=600)
    assert proc.returncode == 143, "".join(lines) + rest + err
    assert err.strip().count("\n") == 0 and not (tmp_path / "R.md").exists(), err
    log = _run_study(argv[3:], cwd=tmp_path)
    assert "full seed 0: reusing" in log and (tmp_path / "R.md").is_file()
