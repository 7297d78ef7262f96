"""Is a user's depth file in the unit it is read with?  Sanity checks that can fire.

A 16-bit depth PNG holds integers; prjax reads metres = value / ``depth_scale`` (256, the
KITTI convention, is the default; 1000 reads millimetres). A wrong scale is silent by
construction: millimetres read with 256 come out 1000 / 256 = 3.9x too deep, and
uint16 / 256 never exceeds 256 m, so the "> 300 m" test of
:func:`prjax.data.io.check_metres` cannot fire for the default scale. The rules below use
the evidence a frame carries instead. ``d`` is the decoded depth (metres) at the valid
(> 0) pixels, ``s`` the scale a PNG is read with.

1. **Ground truth against sparse input** (strong evidence: :class:`DataError`). Where both
   maps have a point (at least ``MIN_COMMON_POINTS`` pixels), the median of gt / sparse must
   lie within a factor ``MAX_RATIO`` (1.5) of 1. Measurements of one scene agree to a few per
   cent (KITTI's LiDAR and its accumulated ground truth; points drawn from the ground truth
   agree exactly); unit mix-ups give 1000/256 = 3.91, 256/1000, 1000 (a millimetre .npy),
   ... The message names the factor and, when one file is a PNG and the other a .npy
   (metres by definition), the ``--depth_scale`` that makes them agree.
2. **Implausibly far** (strong: :class:`DataError`). A depth PNG whose median point lies
   beyond ``MAX_MEDIAN`` (80 m) is no depth-completion frame: indoor sensors reach about
   10 m and driving LiDAR has medians of 5-40 m. Outdoor millimetres (medians over 20 m)
   read with 256 end up here.
3. **Looks like millimetres** (weak: one ``warning:`` line on stderr for all the frames of a
   call, never silent). For a sparse PNG (or, for frames whose points are drawn from their ground
   truth, the ground-truth PNG) read with a scale below 500 (the default 256):

   * indoor millimetres: median ``d`` >= ``MM_MEDIAN`` (5 m) while the deepest point, read as
     millimetres, is <= ``MM_MAX`` (12 m). Indoor millimetre maps (Kinect-like medians 1-5 m,
     nothing beyond ~10 m) read with 256 have medians of 4-20 m and nothing beyond 47 m;
     correct x256 frames rarely look like that: outdoor LiDAR reaches far beyond 47 m (KITTI:
     70-90 m) and indoor x256 frames have medians below 5 m;
   * far: median ``d`` in [``WARN_MEDIAN``, ``MAX_MEDIAN``) = [40, 80) m, where outdoor
     millimetres read with 256 land and real frames hardly ever do.

   Without ground truth there is no unit-free evidence (indoor millimetres read with 256 look
   like an outdoor scene), hence a warning that says what to pass, not an error.

No rule can see one wrong unit in both the sparse input and the ground truth when the decoded
range still looks like some scene (x256 frames read with 1000 have indoor-like medians of
~3.6 m): check the numbers of one frame whose depth you know. ``.npy`` files hold metres;
millimetres there are caught by :func:`prjax.data.io.check_metres` (median > 200 m).
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

from prjax.data import io
from prjax.errors import DataError

MAX_RATIO = 1.5            # rule 1: median gt / sparse outside [1/1.5, 1.5] -> error
MIN_COMMON_POINTS = 20     # rule 1: pixels where both maps have a value
MAX_MEDIAN = 80.0          # rule 2: median depth of a PNG beyond this (m) -> error
WARN_MEDIAN = 40.0         # rule 3: median in [40, 80) m -> warning
MM_MEDIAN = 5.0            # rule 3: median >= 5 m ...
MM_MAX = 12.0              # ... and deepest point <= 12 m when read as millimetres -> warning
MM_RULE_MAX_SCALE = 500.0  # rule 3 applies to scales below this (not to millimetre-like scales)

# Factors a unit mix-up produces (gt / sparse), with their usual cause.
KNOWN_FACTORS = {1000 / 256: "1000/256", 256 / 1000: "256/1000", 1000.0: "1000", 1 / 1000: "1/1000",
                 256.0: "256", 1 / 256: "1/256"}

__all__ = ["check_frame", "check_sparse_arrays", "frame_evidence", "warn_units"]


DEFAULT_FLAG = "--depth_scale"   # the option that sets the scale (predict, evaluate); train: --config.data.depth_scale


def _pass(flag: str, value) -> str:
    """The option ``flag`` set to ``value`` as the command takes it: ``--depth_scale 1000`` or, for a config field,
    ``--config.data.depth_scale=1000``."""
    return f"{flag}={value}" if flag.startswith("--config.") else f"{flag} {value}"


def _is_png(path) -> bool:
    return str(path).lower().endswith(".png")


def _nice_scale(x: float) -> str:
    """A scale for the message: 256 or 1000 when ``x`` is within 3 % of one, else rounded."""
    for s in (256.0, 1000.0, 100.0, 1.0):
        if abs(x / s - 1) < 0.03:
            return f"{s:g}"
    return f"{x:.4g}"


def _factor_name(r: float) -> str:
    for f, name in KNOWN_FACTORS.items():
        if abs(r / f - 1) < 0.03:
            return f" (= {name})"
    return ""


def _check_ratio(sparse, gt, sparse_path, gt_path, scale: float, flag: str = DEFAULT_FLAG) -> None:
    both = (sparse > 0) & (gt > 0)
    n = int(both.sum())
    if n < MIN_COMMON_POINTS:
        return
    r = float(np.median(gt[both] / sparse[both]))
    if 1 / MAX_RATIO <= r <= MAX_RATIO:
        return
    sp_png, gt_png = _is_png(sparse_path), _is_png(gt_path)
    if sp_png and not gt_png:
        advice = (f"the sparse PNG reads right with {_pass(flag, _nice_scale(scale / r))} if the .npy ground "
                  "truth is in metres")
    elif gt_png and not sp_png:
        advice = (f"the ground-truth PNG reads right with {_pass(flag, _nice_scale(scale * r))} if the .npy "
                  "sparse depth is in metres")
    elif sp_png:
        advice = (f"the two PNGs use different scales, but one {flag} reads both: convert one of them "
                  "(or they are not the same frame)")
    else:
        advice = "both .npy files must hold metres (or they are not the same frame)"
    raise DataError(f"sparse depth and ground truth disagree by a factor {r:.3g}{_factor_name(r)} (median "
                    f"gt / sparse over the {n} pixels where both have a value; one scene agrees within "
                    f"{MAX_RATIO:g}x): {advice}: {sparse_path} and {gt_path}")


def _check_far(depth, path, scale: float, flag: str = DEFAULT_FLAG) -> None:
    if not _is_png(path):
        return
    valid = depth[depth > 0]
    if not valid.size:
        return
    med = float(np.median(valid))
    if med <= MAX_MEDIAN:
        return
    if scale < 1000:
        hint = f"if it holds millimetres, pass {_pass(flag, 1000)} (median {med * scale / 1000:.1f} m then)"
    else:
        hint = f"check the file's unit and {flag}"
    raise DataError(f"depth PNG read with {_pass(flag, f'{scale:g}')} has its median point {med:.0f} m away "
                    f"(max {float(valid.max()):.0f} m), beyond the range of depth sensors (median <= "
                    f"{MAX_MEDIAN:g} m); {hint}: {path}")


def check_frame(sparse: np.ndarray | None, gt: np.ndarray | None, *, sparse_path, gt_path=None,
                scale: float = 256.0, flag: str = DEFAULT_FLAG) -> None:
    """Rules 1 and 2 of the module docstring for one frame (decoded metres); DataError when one fires.
    ``sparse`` None: a frame whose points are drawn from ``gt`` (rule 2 only). ``flag``: the option of the
    command that sets the scale, named in the advice (``--depth_scale``; train: ``--config.data.depth_scale``)."""
    if sparse is not None:
        _check_far(sparse, sparse_path, scale, flag)
    if gt is not None and gt_path is not None:
        _check_far(gt, gt_path, scale, flag)
        if sparse is not None:
            _check_ratio(sparse, gt, sparse_path, gt_path, scale, flag)


def check_sparse_arrays(sparse: np.ndarray, what: str = "sparse") -> None:
    """The checks predict runs on a sparse depth file, for arrays already in metres (``(B, H, W[, 1])``, as the
    ONNX helper :func:`prjax.export.onnx_inputs` takes them): NaN / inf (use 0 for "no measurement"),
    negative values, millimetres (:func:`prjax.data.io.check_metres`: median > 200 m or a point > 300 m) and a
    frame without a point; one DataError line naming the frame."""
    for i, frame in enumerate(np.asarray(sparse)):
        name = f"{what} frame {i}"
        if not np.isfinite(frame).all():
            raise DataError(f"{name} holds NaN or inf: use 0 for \"no measurement\"")
        if (frame < 0).any():
            raise DataError(f"{name} holds negative depths (min {float(frame.min()):.3g}); sparse depth is metres, "
                            "0 = no measurement")
        valid = frame[frame > 0]
        if not valid.size:
            raise DataError(f"{name} has no valid (> 0) point: nothing to complete")
        med, mx = float(np.median(valid)), float(valid.max())
        if med > io.MAX_PLAUSIBLE_MEDIAN or mx > io.MAX_PLAUSIBLE_DEPTH:
            raise DataError(f"{name} looks like millimetres, not metres (median {med:.1f}, max {mx:.1f}; expected "
                            f"metres, max {io.MAX_PLAUSIBLE_DEPTH:g}): divide it by 1000")


def frame_evidence(sparse: np.ndarray, sparse_path, scale: float = 256.0) -> str | None:
    """Rule 3 for one sparse map: a short description when it looks like a wrong scale, else None."""
    if not _is_png(sparse_path) or scale >= MM_RULE_MAX_SCALE:
        return None
    valid = sparse[sparse > 0]
    if not valid.size:
        return None
    med, mx = float(np.median(valid)), float(valid.max())
    name = pathlib.Path(sparse_path).name
    as_mm = scale / 1000.0
    if med >= MM_MEDIAN and mx * as_mm <= MM_MAX:
        return (f"{name}: median {med:.1f} m, deepest {mx:.1f} m; as millimetres {med * as_mm:.2f} m and "
                f"{mx * as_mm:.1f} m, an indoor range")
    if WARN_MEDIAN <= med <= MAX_MEDIAN:
        return f"{name}: median {med:.1f} m, far for a depth sensor; as millimetres {med * as_mm:.1f} m"
    return None


def warn_units(evidence, scale: float = 256.0, file=None, what: str = "sparse depth",
               flag: str = DEFAULT_FLAG) -> str | None:
    """Print one ``warning:`` line (stderr) when some frames' :func:`frame_evidence` fired.

    ``evidence``: one entry per frame checked (None = fine); ``what`` names the maps looked at; ``flag``
    the option that sets the scale (as in :func:`check_frame`).
    Returns the line (None when silent).
    """
    evidence = list(evidence)
    hits = [e for e in evidence if e]
    if not hits:
        return None
    line = (f"warning: {len(hits)} of {len(evidence)} {what} PNG(s) look like millimetres read with "
            f"{_pass(flag, f'{scale:g}')} ({hits[0]}); if they hold millimetres, pass {_pass(flag, 1000)} "
            "(a heuristic: a file cannot prove its unit; check a frame whose depth you know)")
    print(line, file=file or sys.stderr, flush=True)
    return line
