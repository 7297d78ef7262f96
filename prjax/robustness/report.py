"""The robustness report: ``robustness.md`` from the result dict (:func:`render_markdown`, one function per
section) and the files of the report (:func:`write_report`: JSON, plots, Markdown)."""
from __future__ import annotations

import json
import math
import pathlib
from typing import Mapping

from prjax import evaluate as ev
from prjax.errors import OutputError, UsageError
from prjax.paths import absolute
from prjax.robustness import plots
from prjax.robustness.settings import REPORT_METRICS, table_scale

__all__ = ["REPORT_FILES", "check_out_dir", "render_markdown", "write_report"]

REPORT_FILES = ("robustness.json", "robustness.md", "density.png", "patterns.png", "beams.png", "noise.png",
                "sparsification.png", "reliability.png")     # every file write_report may write


def _is_report_json(path: pathlib.Path) -> bool:
    try:
        res = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(res, dict) and isinstance(res.get("protocols"), dict) and "settings" in res


def check_out_dir(out, overwrite: bool = False) -> pathlib.Path:
    """Before the sweep: refuse an ``--out`` that is a file or lies under one, and one holding report files
    (:data:`REPORT_FILES`) that prjax robustness did not write, unless ``overwrite`` (predict's and export's
    rule: prjax replaces its own files, nobody else's). Its own: the files of a folder whose
    ``robustness.json`` is a robustness report."""
    out = absolute(out)
    for p in [out, *out.parents]:
        if p.exists() and not p.is_dir():
            what = "is a file" if p == out else f"lies under the file {p}"
            raise UsageError(f"--out {out} {what}: give a folder for the robustness report")
    if not out.is_dir() or overwrite or _is_report_json(out / "robustness.json"):
        return out
    foreign = [f for f in REPORT_FILES if (out / f).exists()]
    if foreign:
        raise UsageError(f"--out {out} already holds {', '.join(foreign)}, not written by prjax robustness: pass "
                         "--overwrite to replace them, or choose another folder")
    return out


def write_report(res: dict, out) -> None:
    """``robustness.json``, the plots and ``robustness.md`` in ``out``."""
    out = absolute(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "robustness.json").write_text(json.dumps(res, indent=2, default=ev.json_default))
        plots.plot_density(res, out / "density.png")
        plots.plot_patterns(res, out / "patterns.png")
        if "skipped" not in res["protocols"]["beams"]:
            plots.plot_beams(res, out / "beams.png")
        plots.plot_noise(res, out / "noise.png")
        cal = res["protocols"]["calibration"]
        if "skipped" not in cal:
            plots.plot_sparsification(cal, out / "sparsification.png")
            plots.plot_reliability(cal["reliability"], out / "reliability.png")
        (out / "robustness.md").write_text(render_markdown(res) + "\n")
    except OSError as e:
        raise OutputError(f"cannot write the robustness report in {out}: {e}") from e


def render_markdown(res: dict) -> str:
    """robustness.md from the result dict (pure: no JAX)."""
    sections = (_header, _standard_section, _density_section, _patterns_section, _beams_section, _noise_section,
                _calibration_section)
    return "\n".join(line for section in sections for line in section(res))


def _header(res: dict) -> list[str]:
    methods = res["methods"]
    _, u = table_scale(res["units"])
    L = [f"# Robustness report: {res['label']}", ""]
    if res.get("command"):
        L += [f"`{res['command']}`", ""]
    scene = f" ({res['scene']})" if res.get("scene") else ""
    L += [f"- checkpoint: `{res['checkpoint']}` (step {res['step']}, model `{res['model']}`)",
          f"- data: {res['dataset']}{scene}" + (f", `{res['data_path']}`" if res.get("data_path") else ""),
          f"- frames: {len(res['frames'])} (seed {res['seed']}, indices {res['frame_indices']})"
          + (f"; skipped {len(res['skipped_frames'])}: "
             + "; ".join(f"{x['frame']} ({x['reason']})" for x in res["skipped_frames"]) if res["skipped_frames"]
             else ""),
          f"- settings: {'quick (a subset, for a smoke run)' if res['quick'] else 'full'}; RMSE and MAE in {u}, "
          "REL as a ratio; means of the per-frame metrics over the valid ground truth"
          + (f" (<= {res['eval_max_depth']:g} m)" if res.get("eval_max_depth") else "")
          + "; the best value of each row in bold",
          f"- methods: {', '.join(methods.values())}; every method sees the same frames and the same sparse "
          "inputs (seeded per frame, protocol and setting: two runs give the same numbers)",
          f"- run time: {res['seconds']:.0f} s", ""]
    return L


def _standard_section(res: dict) -> list[str]:
    std = res["protocols"]["standard"]["settings"][0]
    L = ["## Standard input", "",
         f"Each frame's own sparse input (the dataset's seeded evaluation draw, or KITTI's velodyne_raw; "
         f"{std['mean_points']:.0f} points per frame on average).", ""]
    return L + _method_table(std, res["methods"], res["units"]) + [""]


def _tables(res: dict, protocol: str, first: str, metrics=REPORT_METRICS, caption: str = "{name}:") -> list[str]:
    """One table per metric of the rows of ``protocol``."""
    L = []
    for metric, name in metrics:
        L += [caption.format(name=name, key=protocol), ""] + _metric_table(
            res["protocols"][protocol]["settings"], res["methods"], metric, res["units"], first) + [""]
    return L


def _density_section(res: dict) -> list[str]:
    L = ["## 1. Density", "",
         "Uniform random points of the valid ground truth (OGNI-DC's sparsity sweep), capped at the number of "
         "valid pixels; `points` is the mean number actually drawn.", "",
         "![density](density.png)", ""]
    return L + _tables(res, "density", "requested")


def _patterns_section(res: dict) -> list[str]:
    L = ["## 2. Patterns", "",
         "The same number of points (capped at the valid pixels) uniformly at random, on scan lines "
         "(`prjax.data.sparse.scanline_sparse`) and at image corners clustered on texture "
         "(`keypoint_sparse`, Shi-Tomasi), as OMNI-DC's Robust-DC patterns.", "",
         "![patterns](patterns.png)", ""]
    return L + _tables(res, "patterns", "pattern")


def _beams_section(res: dict) -> list[str]:
    beams = res["protocols"]["beams"]
    L = ["## 3. Fewer LiDAR beams", ""]
    if "skipped" in beams:
        return L + [f"Not measured: {beams['skipped']}.", ""]
    L += [f"Source: {beams['source']}. The points of the standard input are sorted into rings by their "
          "elevation from an approximate LiDAR origin (8 cm above, 27 cm behind the camera), after a "
          "self-alignment of roll, pitch and origin height that makes the elevation histogram sharpest; rings "
          "are the histogram's peaks (method and approximations: `prjax/robustness/rings.py`). Keeping every k-th "
          "ring turns the scan into one of about 64 / k beams.", "",
          "| frame | rings found | points | roll [deg] | pitch [deg] | height [m] |", "|---|---|---|---|---|---|"]
    for r in beams["rings"]:
        a = r["alignment"]
        L.append(f"| {r['frame']} | {r['num_rings']} | {r['points']} | {a['roll']:.2f} | {a['pitch']:.2f} | "
                 f"{a['height']:.3f} |")
    L += ["", "![beams](beams.png)", ""]
    return L + _tables(res, "beams", "rings")


def _noise_section(res: dict) -> list[str]:
    L = ["## 4. Outliers and noise", "",
         "Outliers: the given fraction of the standard input's points (rounded) replaced by depths uniform in "
         "[min, max] of the frame's valid ground truth. Noise: every point times 1 + sigma n, n ~ N(0, 1) "
         "(OMNI-DC's Robust-DC noisy inputs).", "", "![outliers and noise](noise.png)", ""]
    for key in ("outliers", "noise"):
        L += _tables(res, key, key, REPORT_METRICS[:2], caption="{name}, {key}:")
    return L


def _calibration_section(res: dict) -> list[str]:
    units = res["units"]
    cal = res["protocols"]["calibration"]
    L = ["## 5. Confidence calibration", ""]
    if "skipped" in cal:
        return L + [f"Not measured: {cal['skipped']}.", ""]
    f, u = table_scale(units)
    rel = cal["reliability"]
    L += ["On the standard input. Sparsification (Ilg et al. 2018): remove the least confident pixels first and "
          "take the RMSE of the rest, against the oracle order (largest true error first) and a seeded random "
          "order; curves divided by the all-pixel RMSE. AUSE = area between the confidence curve and the "
          "oracle's over removed fractions [0, 1) (left Riemann sum, step "
          f"{1 / len(cal['fractions']):g}); 0 = the confidence ranks the pixels exactly by their error. "
          "AURG = area between the random curve and the confidence curve (> 0: better than random).", "",
          f"- AUSE (normalised): **{cal['ause']:.4f}**; in {u}: {cal['ause_abs'] * f:.4g}",
          f"- AURG (normalised): {cal['aurg']:.4f}",
          f"- plane index right on {100 * rel['accuracy_all']:.1f} % of the pixels, mean confidence "
          f"{rel['mean_confidence']:.3f}, ECE {rel['ece']:.3f}", "",
          "![sparsification](sparsification.png) ![reliability](reliability.png)", "",
          "| frame | pixels | RMSE [" + u + "] | AUSE | AURG |", "|---|---|---|---|---|"]
    for r in cal["per_frame"]:
        L.append(f"| {r['frame']} | {r['pixels']} | {_fmt(r['rmse'], 'rmse', units)} | {r['ause']:.4f} | "
                 f"{r['aurg']:.4f} |")
    L += ["", "Reliability diagram (pixels binned by confidence; accuracy = plane index equals the ground "
          "truth's plane, `prjax.pr.encode`):", "",
          "| confidence bin | pixels | mean confidence | accuracy |", "|---|---|---|---|"]
    e = rel["edges"]
    for b in range(len(e) - 1):
        if rel["count"][b]:
            L.append(f"| {e[b]:.1f}-{e[b + 1]:.1f} | {rel['count'][b]} | {rel['confidence'][b]:.3f} | "
                     f"{rel['accuracy'][b]:.3f} |")
    L.append("")
    return L


# ============================================================================ table cells
def _fmt(v, metric: str, units: str) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if metric == "rel":
        return f"{v:.4f}"
    f, _ = table_scale(units)
    return f"{v * f:.1f}" if units == "kitti" else f"{v * f:.4f}"


def _row_label(r: dict) -> str:
    capped = r.get("capped_frames", 0)
    return r["label"] + (f" (capped on {capped} of {len(r['frames'])} frames)" if capped else "")


def _bold_best(vals: list, metric: str, units: str) -> list[str]:
    finite = [v for v in vals if v is not None and math.isfinite(v)]
    best = min(finite) if finite else None
    return [(f"**{_fmt(v, metric, units)}**" if v is not None and v == best else _fmt(v, metric, units)) for v in vals]


def _metric_table(rows: list[dict], methods: Mapping[str, str], metric: str, units: str, first: str) -> list[str]:
    head = f"| {first} | points (mean) | " + " | ".join(methods.values()) + " |"
    lines = [head, "|" + "---|" * (len(methods) + 2)]
    for r in rows:
        cells = _bold_best([r["metrics"][m][metric] for m in methods], metric, units)
        lines.append(f"| {_row_label(r)} | {r['mean_points']:.0f} | " + " | ".join(cells) + " |")
    return lines


def _method_table(row: dict, methods: Mapping[str, str], units: str) -> list[str]:
    """One input, one line per method, RMSE / MAE / REL columns."""
    _, u = table_scale(units)
    lines = [f"| method | RMSE [{u}] | MAE [{u}] | REL |", "|---|---|---|---|"]
    cols = {metric: _bold_best([row["metrics"][m][metric] for m in methods], metric, units)
            for metric, _ in REPORT_METRICS}
    for j, label in enumerate(methods.values()):
        lines.append(f"| {label} | " + " | ".join(cols[metric][j] for metric, _ in REPORT_METRICS) + " |")
    return lines
