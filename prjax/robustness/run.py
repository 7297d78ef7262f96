"""The robustness run: the frames, the network and the baselines on every protocol's inputs, the result
dict (``robustness.json``) and the report (:mod:`prjax.robustness.report`)."""
from __future__ import annotations

import copy
import dataclasses
import time
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from prjax import baselines as bl
from prjax import depth as depth_lib
from prjax import evaluate as ev
from prjax import metrics as metrics_lib
from prjax.checkpoint import Checkpoint, load_checkpoint
from prjax.errors import DataError, UsageError
from prjax.readout import inference_fn
from prjax.robustness import protocols
from prjax.robustness.calibration import calibration_frame, calibration_summary, sparsification_fractions
from prjax.robustness.protocols import Frame, Sweep
from prjax.robustness.report import check_out_dir, write_report
from prjax.robustness.settings import FULL, QUICK, Settings, protocol_rng, select_frames

__all__ = ["run_robustness"]

SWEEPS = ("standard", "density", "patterns", "beams", "outliers", "noise")


def _lidar_input(cfg, lidar: str) -> tuple[bool, str]:
    """(is the standard sparse input a LiDAR scan, why) for ``lidar`` = auto | yes | no."""
    d = cfg.data
    if lidar == "yes":
        return True, "--lidar yes"
    if lidar == "no":
        return False, "--lidar no"
    if lidar != "auto":
        raise UsageError(f"--lidar must be auto, yes or no, got {lidar!r}")
    if d.dataset == "kitti":
        return True, "KITTI velodyne_raw"
    if d.dataset == "synthetic" and d.scene == "outdoor" and d.sparse in ("lidar", "given"):
        return True, "synthetic outdoor LiDAR (prjax.data.sparse.lidar_sparse)"
    what = {"nyu": "NYU: uniform random points", "folder": "folder data (pass --lidar yes for LiDAR scans)",
            "synthetic": f"synthetic {d.scene}: {d.sparse} points"}.get(d.dataset, d.dataset)
    return False, f"the standard input is not a LiDAR scan ({what})"


class _Scorer:
    """The network and the baselines on one frame and one sparse input -> per-method SI metrics."""

    def __init__(self, ck: Checkpoint, baselines: Sequence[str], max_depth):
        self.ck, self.baselines, self.max_depth = ck, tuple(baselines), max_depth
        self.fn = inference_fn(ck.config.model)
        self.net = "prnet" if ck.name == "prnet" else "regression"
        self.methods = (self.net,) + self.baselines
        self.labels = {self.net: ck.label, **{b: bl.LABELS[b] for b in self.baselines}}

    def __call__(self, sample: dict, sparse: np.ndarray, keep_outputs: bool = False):
        gt = sample["gt"][None]
        out = self.fn(self.ck.variables, jnp.asarray(sample["rgb"][None]), jnp.asarray(sparse[None]))
        preds = {self.net: np.asarray(out["depth"][0], np.float32)}
        depth_lib.check_finite(preds[self.net], f"frame {sample.get('name', '')}")
        for b in self.baselines:
            preds[b] = bl.BASELINES[b](sparse)
        scores = {}
        for m, p in preds.items():
            host = {k: float(np.asarray(v)[0]) for k, v in
                    metrics_lib.depth_metrics(p[None], gt, self.max_depth).items()}
            scores[m] = host
        if keep_outputs:
            return scores, {k: np.asarray(v[0]) for k, v in out.items()}
        return scores


def run_robustness(checkpoint, out_dir, *, dataset: str | None = None, data_path=None, height: int = 0,
                   width: int = 0, quick: bool = False, settings: Settings | None = None,
                   max_frames: int | None = None, seed: int = 0, lidar: str = "auto",
                   baselines: Sequence[str] = ev.BASELINE_METHODS, depth_scale: float | None = None,
                   command: str | None = None, verbose: bool = True, overwrite: bool = False) -> dict:
    """Run every protocol on ``checkpoint`` (a :class:`~prjax.checkpoint.Checkpoint` or a path) and write
    ``robustness.md``, ``robustness.json`` and the plots into ``out_dir``; returns the JSON dict.

    ``dataset`` / ``data_path`` / ``height`` / ``width`` select the evaluation data as in
    :func:`prjax.evaluate.prepare_data_config` (default: the checkpoint's config). ``settings``
    (default :data:`FULL`, or :data:`QUICK` with ``quick``); ``max_frames`` overrides its frame
    count (0 = every frame of the split). ``lidar``: whether the standard input is a LiDAR scan
    (auto | yes | no; runs protocol 3). ``out_dir`` is checked first (:func:`check_out_dir`: report files
    that prjax robustness did not write are replaced only with ``overwrite``).
    """
    t_start = time.perf_counter()
    say = print if verbose else (lambda *a, **k: None)
    out = check_out_dir(out_dir, overwrite)
    st = (settings or (QUICK if quick else FULL)).check()
    baselines = bl.check_methods(baselines)
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    cfg = ev.prepare_data_config(copy.deepcopy(ck.config), dataset, data_path, height, width,
                                 depth_scale=depth_scale)
    n_frames = st.max_frames if max_frames is None else int(max_frames)
    if n_frames < 0:
        raise UsageError(f"--max_frames must be >= 0 (0 = all frames), got {n_frames}")
    is_lidar, lidar_reason = _lidar_input(cfg, lidar)
    units = ev.table_units(cfg.data, cfg.model)
    max_depth = float(cfg.get("eval_max_depth", 0.0) or 0.0) or None
    ds = ev.make_eval_dataset(cfg)
    indices = select_frames(len(ds), n_frames, seed)
    scorer = _Scorer(ck, baselines, max_depth)
    say(f"prjax robustness: {ck.label} on {cfg.data.dataset}, {len(indices)} of {len(ds)} frames, "
        f"methods: {', '.join(scorer.labels[m] for m in scorer.methods)}")
    m = _Measurements(scorer, st, seed, is_lidar, calibrate=ck.name == "prnet", max_depth=max_depth)
    for n_done, i in enumerate(indices):
        seconds = m.frame(i, ds.get(i))
        if seconds is not None:
            say(f"  {n_done + 1}/{len(indices)} {m.used[-1]}: {seconds:.1f} s")
    if not m.used:
        raise DataError(f"none of the {len(indices)} selected {cfg.data.dataset} frames has ground truth and a "
                        f"sparse input ({'; '.join(x['frame'] + ': ' + x['reason'] for x in m.skipped[:3])}): "
                        "nothing to measure")
    results = {
        "checkpoint": str(ck.path), "step": ck.step, "model": ck.name, "label": ck.label,
        "dataset": cfg.data.dataset, "scene": cfg.data.scene if cfg.data.dataset == "synthetic" else None,
        "data_path": cfg.data.path or None, "seed": int(seed), "quick": bool(quick),
        "settings": dataclasses.asdict(st), "units": units, "eval_max_depth": max_depth,
        "frame_indices": indices, "frames": m.used, "skipped_frames": m.skipped,
        "methods": {k: scorer.labels[k] for k in scorer.methods}, "protocols": m.protocols(lidar_reason, ck.name),
        "command": command,
    }
    results["seconds"] = time.perf_counter() - t_start
    write_report(results, out)
    say(f"wrote {out / 'robustness.md'} and {out / 'robustness.json'} ({results['seconds']:.0f} s)")
    return results


class _Measurements:
    """Every protocol on each frame (:meth:`frame`), then the result of each (:meth:`protocols`)."""

    def __init__(self, scorer: _Scorer, st: Settings, seed: int, is_lidar: bool, *, calibrate: bool, max_depth):
        self.scorer, self.st, self.seed, self.is_lidar = scorer, st, seed, is_lidar
        self.calibrate, self.max_depth = calibrate, max_depth
        self.sweeps = {p: Sweep(p, scorer.methods) for p in SWEEPS}
        self.rings_info, self.calib_frames, self.used, self.skipped = [], [], [], []
        self.fractions = sparsification_fractions(st.sparsification_steps)

    def frame(self, i: int, s: dict) -> float | None:
        """Measure frame ``i`` (sample ``s``) on every protocol -> the seconds it took; None when it is skipped
        (no ground truth or no standard input)."""
        name = str(s["name"])
        gt, base = s["gt"], s["sparse"]
        n_valid = int((gt > 0).sum())
        if n_valid == 0:
            self.skipped.append({"frame": name, "reason": "no valid ground truth"})
            return None
        if not (base > 0).any():
            self.skipped.append({"frame": name, "reason": "the standard sparse input has no point"})
            return None
        self.used.append(name)
        t0 = time.perf_counter()
        f = Frame(i, s, name, n_valid, int((base > 0).sum()))
        scores, outputs = self.scorer(s, base, keep_outputs=True)
        self.sweeps["standard"].add("standard", "standard input", name, f.n_base, scores)
        for level_sweep in ("outliers", "noise"):
            self.sweeps[level_sweep].add(0.0, "0 % (standard input)", name, f.n_base, scores)

        def score(sp):
            return self.scorer(s, sp)

        st, seed, sw = self.st, self.seed, self.sweeps
        protocols.density(sw["density"], f, st, seed, score)
        protocols.patterns(sw["patterns"], f, st, seed, score)
        if self.is_lidar:
            self.rings_info.append(protocols.beams(sw["beams"], f, st, score, scores))
        protocols.outliers(sw["outliers"], f, st, seed, score)
        protocols.noise(sw["noise"], f, st, seed, score)
        if self.calibrate:
            c = calibration_frame(outputs["depth"], gt, outputs["confidence"], outputs["plane_index"],
                                  outputs["planes"], protocol_rng(seed, i, "calibration"), fractions=self.fractions,
                                  bins=st.reliability_bins, max_depth=self.max_depth)
            if c:
                c["frame"] = name
                self.calib_frames.append(c)
        return time.perf_counter() - t0

    def protocols(self, lidar_reason: str, model_name: str) -> dict:
        """The ``protocols`` item of the result: every sweep's rows, the rings found, the calibration."""
        out = {k: v.result() for k, v in self.sweeps.items()}
        if self.is_lidar:
            out["beams"].update({"source": lidar_reason, "rings": self.rings_info,
                                 "method": "elevation histogram peaks after self-alignment (prjax.robustness)"})
        else:
            out["beams"] = {"skipped": lidar_reason}
        if not self.calibrate:
            out["calibration"] = {"skipped": f"the checkpoint is a {model_name} network: it has no per-pixel "
                                             "confidence (only PR-Net's max softmax probability is measured)"}
        elif not self.calib_frames:
            out["calibration"] = {"skipped": "no frame with valid ground truth"}
        else:
            out["calibration"] = calibration_summary(self.calib_frames, self.fractions, self.st.reliability_bins)
        return out
