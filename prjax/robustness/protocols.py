"""The input protocols of the robustness report, per frame: each draws or changes the frame's sparse
input its own way and scores every method on it (:class:`Sweep` collects the rows).

1. density: :func:`density` (uniform points of the valid ground truth, capped at the valid pixels);
2. patterns: :func:`patterns` (uniform, scan lines, keypoints: :func:`prjax.data.sparse.pattern_sparse`);
3. fewer LiDAR beams: :func:`beams` (the rings of :mod:`prjax.robustness.rings`, every k-th kept);
4. outliers and noise: :func:`outliers` / :func:`add_outliers`, :func:`noise` / :func:`add_depth_noise`.

Calibration (5) is :mod:`prjax.robustness.calibration`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping, Sequence

import numpy as np

from prjax import metrics as metrics_lib
from prjax.data.sparse import PATTERNS, pattern_sparse, uniform_sparse
from prjax.errors import UsageError
from prjax.robustness.rings import find_rings, reduce_beams
from prjax.robustness.settings import Settings, ordinal, protocol_rng, setting_id

__all__ = ["Frame", "Sweep", "add_depth_noise", "add_outliers", "beams", "density", "noise", "outlier_count",
           "outliers", "patterns"]


# ============================================================================ protocol 4: the changes
def outlier_count(num_points: int, fraction: float) -> int:
    """How many of ``num_points`` input points :func:`add_outliers` replaces: ``fraction * num_points``
    rounded to the nearest integer (halves up)."""
    return int(math.floor(float(fraction) * int(num_points) + 0.5))


def add_outliers(sparse, gt, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """``sparse`` with :func:`outlier_count` of its ``n`` points (drawn without replacement) replaced by
    depths uniform in [min, max] of the valid ``gt`` (of ``sparse`` when ``gt`` has no valid pixel)."""
    if not 0 <= fraction <= 1:
        raise UsageError(f"the outlier fraction must be in [0, 1], got {fraction}")
    d = np.array(sparse, np.float32, copy=True)
    flat = d.reshape(-1)
    pts = np.flatnonzero(flat > 0)
    m = outlier_count(pts.size, fraction)
    if m == 0:
        return d
    ref = np.asarray(gt).reshape(-1)
    ref = ref[ref > 0] if (ref > 0).any() else flat[pts]
    lo, hi = float(ref.min()), float(ref.max())
    pick = rng.choice(pts, size=m, replace=False)
    flat[pick] = rng.uniform(lo, hi, size=m).astype(np.float32)
    return d


def add_depth_noise(sparse, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Each point of ``sparse`` times ``1 + sigma * n``, ``n ~ N(0, 1)`` (depth-proportional noise), floored
    at 1 % of its depth so that it stays a measurement (> 0)."""
    if not sigma >= 0:
        raise UsageError(f"the noise sigma must be >= 0, got {sigma}")
    d = np.array(sparse, np.float32, copy=True)
    flat = d.reshape(-1)
    pts = np.flatnonzero(flat > 0)
    noisy = flat[pts] * (1.0 + sigma * rng.standard_normal(pts.size))
    flat[pts] = np.maximum(noisy, 0.01 * flat[pts]).astype(np.float32)
    return d


# ============================================================================ the rows of a protocol
def _mean(rows: Sequence[dict]) -> dict:
    rows = [r for r in rows if r.get("num_valid", 0) > 0]
    if not rows:
        return {k: None for k in metrics_lib.METRIC_KEYS}
    return {k: float(np.mean([r[k] for r in rows])) for k in metrics_lib.METRIC_KEYS}


class Sweep:
    """One protocol's settings: per setting, per method, the per-frame metrics and input sizes."""

    def __init__(self, name: str, methods: Sequence[str]):
        self.name, self.methods = name, tuple(methods)
        self.settings: dict = {}

    def add(self, key, label: str, frame: str, points: int, scores: dict, info: Mapping | None = None,
            **per_frame):
        """One frame's scores of setting ``key``; ``info`` describes the setting, ``per_frame`` values
        (e.g. ``capped=True``) are collected into one list per name."""
        s = self.settings.setdefault(key, {"setting": key, "label": label, **(info or {}), "frames": [],
                                           "points": [], "per_frame": {m: [] for m in self.methods}})
        s["frames"].append(frame)
        s["points"].append(int(points))
        for k, v in per_frame.items():
            s.setdefault(k, []).append(v)
        for m in self.methods:
            s["per_frame"][m].append(scores[m])

    def result(self) -> dict:
        out = []
        for s in self.settings.values():
            row = {k: v for k, v in s.items() if k != "per_frame"}
            row["mean_points"] = float(np.mean(s["points"])) if s["points"] else 0.0
            if "capped" in s:
                row["capped_frames"] = int(sum(s["capped"]))
            row["metrics"] = {m: _mean(s["per_frame"][m]) for m in self.methods}
            row["per_frame_rmse"] = {m: [r["rmse"] for r in s["per_frame"][m]] for m in self.methods}
            out.append(row)
        return {"settings": out}


@dataclasses.dataclass(frozen=True)
class Frame:
    """One evaluation frame of the report: its index in the split, the sample, its name and point counts."""
    index: int
    sample: dict
    name: str
    n_valid: int               # pixels with valid ground truth
    n_base: int                # points of the standard input

    @property
    def gt(self) -> np.ndarray:
        return self.sample["gt"]

    @property
    def base(self) -> np.ndarray:
        """The standard input: the frame's own sparse input from the dataset."""
        return self.sample["sparse"]


Score = Callable[[np.ndarray], dict]       # a sparse input of the frame -> per-method SI metrics


# ============================================================================ the protocols, per frame
def density(sweep: Sweep, f: Frame, st: Settings, seed: int, score: Score) -> None:
    """Protocol 1: ``st.densities`` uniform points of the valid ground truth (all of it when fewer are valid)."""
    for num in st.densities:
        sp = uniform_sparse(f.gt, int(num), protocol_rng(seed, f.index, "density", int(num)))
        sweep.add(int(num), f"{num} points", f.name, int((sp > 0).sum()), score(sp), {"requested": int(num)},
                  capped=f.n_valid < int(num))


def patterns(sweep: Sweep, f: Frame, st: Settings, seed: int, score: Score) -> None:
    """Protocol 2: the same number of points (capped at the valid pixels) in each of ``st.patterns``."""
    for pattern in st.patterns:
        num = min(int(st.pattern_points), f.n_valid)
        sp = pattern_sparse(pattern, f.gt, f.sample["rgb"], num,
                            protocol_rng(seed, f.index, "patterns", PATTERNS.index(pattern)))
        sweep.add(pattern, pattern, f.name, int((sp > 0).sum()), score(sp),
                  {"requested": int(st.pattern_points)}, capped=f.n_valid < int(st.pattern_points))


def beams(sweep: Sweep, f: Frame, st: Settings, score: Score, standard_scores: dict) -> dict:
    """Protocol 3: the standard input's rings (:func:`prjax.robustness.rings.find_rings`), every k-th of them
    kept for k in ``st.beam_steps``; returns what was found about the rings of this frame."""
    rs = find_rings(f.base, f.sample["K"])
    info = {"frame": f.name, "num_rings": rs.num_rings, "points": f.n_base, "alignment": rs.alignment.to_dict(),
            "elevations": [round(float(e), 3) for e in rs.elevations],
            "points_per_ring": rs.points_per_ring().tolist()}
    sweep.add(1, "all rings", f.name, f.n_base, standard_scores, {"keep_every": 1})
    for k in st.beam_steps:
        sp = reduce_beams(f.base, rs, k)
        if not (sp > 0).any():
            continue
        sweep.add(int(k), f"every {ordinal(k)} ring", f.name, int((sp > 0).sum()), score(sp), {"keep_every": int(k)})
    return info


def outliers(sweep: Sweep, f: Frame, st: Settings, seed: int, score: Score) -> None:
    """Protocol 4a: ``st.outlier_fractions`` of the standard input's points replaced (:func:`add_outliers`)."""
    for frac in st.outlier_fractions:
        sp = add_outliers(f.base, f.gt, frac, protocol_rng(seed, f.index, "outliers", setting_id(frac)))
        sweep.add(float(frac), f"{100 * frac:g} % outliers", f.name, int((sp > 0).sum()), score(sp),
                  replaced=outlier_count(f.n_base, frac))


def noise(sweep: Sweep, f: Frame, st: Settings, seed: int, score: Score) -> None:
    """Protocol 4b: depth-proportional noise of ``st.noise_sigmas`` on the standard input (:func:`add_depth_noise`)."""
    for sg in st.noise_sigmas:
        sp = add_depth_noise(f.base, sg, protocol_rng(seed, f.index, "noise", setting_id(sg)))
        sweep.add(float(sg), f"sigma {100 * sg:g} %", f.name, int((sp > 0).sum()), score(sp))
