"""Learning-free depth completion baselines (numpy + OpenCV, host side).

Baselines that need no training, used as reference points next to PR-Net (the
registry :data:`BASELINES`, in the order every table shows them):

* :func:`linear_fill`: barycentric (linear) interpolation over the Delaunay
  triangulation of the valid points (``scipy.interpolate.LinearNDInterpolator``),
  nearest neighbour outside their convex hull. The bar a network has to clear.
* :func:`classical_fill`: morphological filling in the style of Ku, Harakeh and
  Waslander, "In Defense of Classical Image Processing: Fast Depth Completion on
  the CPU" (CRV 2018, "IP-Basic"), written from the paper's description.
* :func:`nearest_fill`: nearest-neighbour interpolation of the valid points
  (a Voronoi partition of the image), via OpenCV's distance transform.
* :func:`mean_fill`: the mean valid depth everywhere (a constant; the floor to beat).

:func:`triangle_spread` is not a fill: the relative depth range of each pixel's Delaunay triangle, where
linear interpolation is trusted at inference (``model.inference_flat_spread``, :mod:`prjax.model`).

Conventions as everywhere in prjax: depth in metres, 0 = no measurement. Every
function takes one sparse map, ``(H, W)`` or ``(H, W, 1)``, and returns a dense
``(H, W, 1)`` float32 map in metres that is > 0 at every pixel.
:func:`fill_batch` applies one to a ``(B, H, W, 1)`` batch.

Every output value lies in ``[min(sparse valid), max(sparse valid)]``: all the
operations below are max/min filters, medians, convex averages or copies, so
no baseline extrapolates beyond the range of its input.
"""
from __future__ import annotations

from typing import Callable

import cv2
import numpy as np
import scipy.interpolate
import scipy.spatial
import threadpoolctl

from prjax.errors import UsageError

__all__ = [
    "BASELINES",
    "LABELS",
    "check_methods",
    "classical_fill",
    "diamond_kernel",
    "fill_batch",
    "flat_weight",
    "linear_fill",
    "mean_fill",
    "nearest_fill",
    "spread_feature",
    "triangle_spread",
]


def diamond_kernel(size: int) -> np.ndarray:
    """A ``size`` x ``size`` uint8 diamond (L1 ball) structuring element; size odd."""
    if size < 1 or size % 2 == 0:
        raise ValueError(f"diamond kernel size must be a positive odd integer, got {size}")
    r = size // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (np.abs(yy) + np.abs(xx) <= r).astype(np.uint8)


def _full_kernel(size: int) -> np.ndarray:
    if size < 1 or size % 2 == 0:
        raise ValueError(f"kernel size must be a positive odd integer, got {size}")
    return np.ones((size, size), np.uint8)


def _check_sparse(sparse, name: str = "sparse") -> np.ndarray:
    """Validate one sparse map and return it as a contiguous (H, W) float32 array."""
    a = np.asarray(sparse)
    if a.ndim == 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(
            f"{name} must have shape (H, W) or (H, W, 1), got {np.shape(sparse)}; "
            "use fill_batch for (B, H, W, 1) batches"
        )
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} is empty: shape {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if np.isnan(a).any():
        raise ValueError(f"{name} contains NaN; use 0 to mark missing depth")
    if np.isinf(a).any():
        raise ValueError(f"{name} contains inf; use 0 to mark missing depth")
    if (a < 0).any():
        raise ValueError(f"{name} contains negative depth ({a.min()} m); use 0 to mark missing depth")
    if not (a > 0).any():
        raise ValueError(f"{name} has no valid (> 0) depth: nothing to complete")
    return a


def nearest_fill(sparse) -> np.ndarray:
    """Nearest-neighbour interpolation of the valid (> 0) points of ``sparse``.

    Every pixel takes the depth of its nearest valid pixel (a Voronoi split of the
    image). ``cv2.distanceTransformWithLabels`` with ``DIST_LABEL_PIXEL`` labels
    each pixel with its nearest zero pixel of the source; the source is "is this
    pixel empty", so its zero pixels are exactly the valid points, and the labels
    map one-to-one to their depths. The distance is OpenCV's 5x5-mask
    approximation of the Euclidean distance (the precise mask is not available
    with labels), so on pixels almost equidistant from two points the choice may
    differ from the exact Voronoi split.

    Args:
      sparse: (H, W) or (H, W, 1) depth in metres, 0 = no measurement.

    Returns:
      (H, W, 1) float32 metres, > 0 everywhere; valid input pixels keep their value.

    Raises:
      ValueError: wrong rank, NaN/inf/negative values, or no valid point.
    """
    d = _check_sparse(sparse)
    valid = d > 0
    empty = (~valid).astype(np.uint8)
    if not empty.any():
        return d[..., None].copy()
    _, labels = cv2.distanceTransformWithLabels(
        empty, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    lut = np.zeros(int(labels.max()) + 1, np.float32)
    lut[labels[valid]] = d[valid]
    out = lut[labels]
    # Every label belongs to a valid pixel, so out > 0; keep the input exactly.
    out[valid] = d[valid]
    return out[..., None]


def classical_fill(
    sparse,
    max_depth: float = 100.0,
    *,
    dilation_kernel: int = 5,
    close_kernel: int = 5,
    small_fill_kernel: int = 7,
    large_fill_kernel: int = 31,
    extrapolate: bool = True,
    median: bool = True,
    blur: str | None = "bilateral",
    fallback: str = "nearest",
) -> np.ndarray:
    """Classical morphological depth completion in the style of IP-Basic (Ku et al. 2018).

    Steps, as described in the paper (all on the *inverted* depth, so that a max
    filter prefers the nearer of two competing points, which keeps foreground
    edges sharp):

    1. invert: ``max_depth - d`` on valid pixels, 0 stays empty;
    2. dilate with a ``dilation_kernel`` diamond kernel;
    3. close small holes (morphological closing, full ``close_kernel`` kernel);
    4. fill small holes: empty pixels take a ``small_fill_kernel`` dilation;
    5. if ``extrapolate``: in each column, copy the highest (top-most) valid value
       up to the top of the frame (the LiDAR sees nothing above its top beam);
    6. fill large holes: empty pixels take a ``large_fill_kernel`` dilation;
    7. fallback (not in the paper): pixels still empty (possible with very sparse
       inputs, e.g. NYU-like 500 random points, or with ``extrapolate=False``)
       take the value of their nearest filled pixel (:func:`nearest_fill`), so
       that no pixel stays empty before blurring;
    8. if ``median``: 5x5 median blur (removes outliers left by the dilations);
    9. ``blur``: ``"bilateral"`` (5 px, preserves edges), ``"gaussian"`` (5x5)
       or ``None``;
    10. re-invert: ``max_depth - value``.

    The paper's kernel sizes (default here) were chosen for KITTI at 1216x352.

    Args:
      sparse: (H, W) or (H, W, 1) depth in metres, 0 = no measurement.
      max_depth: inversion constant in metres; every valid depth must be below it.
      dilation_kernel, close_kernel, small_fill_kernel, large_fill_kernel: odd sizes.
      extrapolate: step 5 on/off.
      median: step 8 on/off.
      blur: step 9, one of "bilateral", "gaussian", None.
      fallback: step 7, "nearest" or "none" (then remaining holes are an error).

    Returns:
      (H, W, 1) float32 metres, > 0 everywhere, within the range of the valid input.

    Raises:
      ValueError: wrong rank, NaN/inf/negative values, no valid point, a depth
        >= max_depth, bad options, or (fallback="none") pixels left empty.
    """
    d = _check_sparse(sparse)
    if not np.isfinite(max_depth) or max_depth <= 0:
        raise ValueError(f"max_depth must be a positive finite number, got {max_depth}")
    if blur not in ("bilateral", "gaussian", None):
        raise ValueError(f"blur must be 'bilateral', 'gaussian' or None, got {blur!r}")
    if fallback not in ("nearest", "none"):
        raise ValueError(f"fallback must be 'nearest' or 'none', got {fallback!r}")
    valid = d > 0
    dmin, dmax = float(d[valid].min()), float(d[valid].max())
    if dmax >= max_depth:
        raise ValueError(
            f"sparse depth reaches {dmax:.3f} m >= max_depth={max_depth}; pass a larger max_depth"
        )
    max_depth = np.float32(max_depth)

    # 1. invert (valid inverted values are > 0, empty pixels are 0).
    inv = np.where(valid, max_depth - d, np.float32(0)).astype(np.float32)
    # 2. diamond dilation.
    inv = cv2.dilate(inv, diamond_kernel(dilation_kernel))
    # 3. small hole closure.
    inv = cv2.morphologyEx(inv, cv2.MORPH_CLOSE, _full_kernel(close_kernel))
    # 4. small hole fill.
    dil = cv2.dilate(inv, _full_kernel(small_fill_kernel))
    inv = np.where(inv > 0, inv, dil)
    # 5. extend the top-most valid value of each column to the top of the frame.
    if extrapolate:
        filled = inv > 0
        has = filled.any(axis=0)
        top = np.argmax(filled, axis=0)  # first filled row per column
        rows = np.arange(inv.shape[0])[:, None]
        above = (rows < top[None, :]) & has[None, :]
        top_val = inv[top, np.arange(inv.shape[1])]
        inv = np.where(above, top_val[None, :], inv)
    # 6. large hole fill.
    dil = cv2.dilate(inv, _full_kernel(large_fill_kernel))
    inv = np.where(inv > 0, inv, dil)
    # 7. fallback for whatever is still empty.
    if not (inv > 0).all():
        if fallback == "none":
            raise ValueError(
                f"{int((inv <= 0).sum())} pixels left empty after the large hole fill "
                "(input too sparse); use fallback='nearest'"
            )
        inv = nearest_fill(inv)[..., 0]
    # 8-9. blurs, on a map without holes.
    if median:
        inv = cv2.medianBlur(inv, 5)
    if blur == "bilateral":
        inv = cv2.bilateralFilter(inv, 5, 1.5, 2.0)
    elif blur == "gaussian":
        inv = cv2.GaussianBlur(inv, (5, 5), 0)
    # 10. re-invert; clip guards against float rounding in the blurs.
    out = np.clip(max_depth - inv, dmin, dmax).astype(np.float32)
    return out[..., None]


# LinearNDInterpolator's barycentric transforms are one small LAPACK call per triangle; with OpenBLAS's
# threads each call wakes them, and on a busy machine (training beside it: the data threads of a
# model.prior_fill="linear" run) a frame took 10-30 s instead of 0.2 s (bench/RESULTS.md). One thread.
_ONE_BLAS_THREAD = threadpoolctl.ThreadpoolController()


def linear_fill(sparse) -> np.ndarray:
    """Linear interpolation of the valid (> 0) points of ``sparse`` over their Delaunay triangulation.

    Inside the convex hull of the points every pixel is the barycentric combination of the
    three corners of its triangle (``scipy.interpolate.LinearNDInterpolator`` on pixel
    coordinates); outside it, and for fewer than three points or points on one line (no
    triangle), the pixel takes its nearest point (:func:`nearest_fill`). Valid input pixels
    keep their value.

    Returns:
      (H, W, 1) float32 metres, > 0 everywhere, within the range of the valid input.

    Raises:
      ValueError: wrong rank, NaN/inf/negative values, or no valid point.
    """
    return _linear_and_spread(sparse, spread=False)[0]


def linear_fill_and_spread(sparse) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`linear_fill`, :func:`triangle_spread`) of ``sparse`` from one Delaunay triangulation of its points
    (the multi-size read-out needs both at the frame's size): the same arrays as the two calls, one
    triangulation fewer."""
    return _linear_and_spread(sparse, spread=True)


def _linear_and_spread(sparse, spread: bool):
    """(linear fill, triangle spread or None) of ``sparse``, sharing the triangulation."""
    d = _check_sparse(sparse)
    out = nearest_fill(d)[..., 0]
    sp = np.full(d.shape, np.inf, np.float32) if spread else None
    v, u = np.nonzero(d > 0)
    if v.size < 3:
        return out[..., None], None if sp is None else sp[..., None]
    with _ONE_BLAS_THREAD.limit(limits=1, user_api="blas"):
        tri = _delaunay(v, u)
        lin = _linear_inside(d, out, v, u, tri)
        return lin, None if sp is None else _spread_inside(d, sp, v, u, tri)


def _delaunay(v, u):
    """The Delaunay triangulation of the points at rows ``v``, columns ``u`` (pixel coordinates x = u, y = v),
    the one :func:`linear_fill` and :func:`triangle_spread` share; None for collinear points (no triangle)."""
    try:
        return scipy.spatial.Delaunay(np.stack([u, v], axis=1).astype(np.float64))
    except scipy.spatial.QhullError:
        return None


def _linear_inside(d, out, v, u, tri) -> np.ndarray:
    """:func:`linear_fill` inside the convex hull of the points (``out`` holds the nearest fill; ``tri``: their
    triangulation, :func:`_delaunay`)."""
    if tri is None:
        return out[..., None]
    gy, gx = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    lin = scipy.interpolate.LinearNDInterpolator(tri, d[v, u].astype(np.float64))(gx, gy)
    inside = np.isfinite(lin)
    out[inside] = lin[inside]
    lo, hi = float(d[v, u].min()), float(d[v, u].max())
    np.clip(out, lo, hi, out=out)                   # barycentric rounding
    out[v, u] = d[v, u]
    return out[..., None].astype(np.float32)


def triangle_spread(sparse) -> np.ndarray:
    """Per pixel, the relative depth range ``(max - min) / min`` of the three corners of the Delaunay triangle
    of the valid (> 0) points that holds it (the triangulation :func:`linear_fill` interpolates over): small
    where the corners agree, as on one surface, large across a depth edge. ``inf`` outside the points' convex
    hull and everywhere for fewer than three points or points on one line (no triangle).

    Returns:
      (H, W, 1) float32, >= 0.

    Raises:
      ValueError: as :func:`linear_fill`.
    """
    d = _check_sparse(sparse)
    out = np.full(d.shape, np.inf, np.float32)
    v, u = np.nonzero(d > 0)
    if v.size < 3:
        return out[..., None]
    with _ONE_BLAS_THREAD.limit(limits=1, user_api="blas"):
        return _spread_inside(d, out, v, u, _delaunay(v, u))


def _spread_inside(d, out, v, u, tri) -> np.ndarray:
    """:func:`triangle_spread` inside the convex hull of the points (``out``: inf; ``tri``: their triangulation)."""
    if tri is None:
        return out[..., None]
    corners = d[v, u][tri.simplices]
    rel = (corners.max(axis=1) - corners.min(axis=1)) / corners.min(axis=1)
    gy, gx = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    s = tri.find_simplex(np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float64)).reshape(d.shape)
    inside = s >= 0
    out[inside] = rel[s[inside]]
    return out[..., None]


def flat_weight(sparse, flat: float) -> np.ndarray:
    """``min(1, spread / flat)`` per pixel (:func:`triangle_spread`): 0 where the pixel's Delaunay triangle is
    flat, 1 across depth edges, outside the points' hull and for ``flat`` = 0. How far a depth keeps its
    departure from linear interpolation in ``linear + w (depth - linear)``: the read-out of
    ``model.inference_flat_spread`` and the training depth of ``loss.flat_spread``. (H, W, 1) float32 in [0, 1]."""
    if not flat:
        return np.ones(np.shape(sparse)[:2] + (1,), np.float32)
    return flat_weight_of(triangle_spread(sparse), flat)


def flat_weight_of(spread, flat: float) -> np.ndarray:
    """:func:`flat_weight` from the spread (:func:`triangle_spread`) of the points, ``flat`` > 0."""
    return np.minimum(1.0, spread / np.float32(flat)).astype(np.float32)


SPREAD_FEATURE_SCALE = 0.2    # the spread at which model.gate_spread's input is 1/2 (O36's pull: 0.2)


def spread_feature(sparse) -> np.ndarray:
    """``model.gate_spread``'s input: ``spread / (spread + 0.2)`` per pixel (:func:`triangle_spread`), in [0, 1]:
    0 on a flat triangle, 1/2 at a spread of 0.2 (:data:`SPREAD_FEATURE_SCALE`), 1 outside the points' hull.
    (H, W, 1) float32."""
    s = triangle_spread(sparse)
    inside = np.isfinite(s)
    s = np.where(inside, s, 0.0)
    return np.where(inside, s / (s + np.float32(SPREAD_FEATURE_SCALE)), 1.0).astype(np.float32)


def mean_fill(sparse) -> np.ndarray:
    """The mean of the valid (> 0) points everywhere: (H, W, 1) float32 metres."""
    d = _check_sparse(sparse)
    return np.full(d.shape + (1,), float(d[d > 0].mean()), np.float32)


def classical_fill_auto(sparse) -> np.ndarray:
    """:func:`classical_fill` with its inversion constant set from the input: max(100 m, 1.1 x max + 1 m)."""
    top = float(np.max(sparse))
    return classical_fill(sparse, max_depth=max(100.0, 1.1 * top + 1.0))


# The baseline registry: name -> fill(sparse) -> dense (H, W, 1); the order of every table.
BASELINES: dict[str, Callable[..., np.ndarray]] = {
    "linear": linear_fill,
    "classical": classical_fill_auto,
    "nearest": nearest_fill,
    "mean_sparse": mean_fill,
}
LABELS = {"linear": "linear interpolation", "classical": "classical fill (IP-Basic)",
          "nearest": "nearest neighbour", "mean_sparse": "mean sparse (constant)"}


def check_methods(names) -> tuple[str, ...]:
    """``--baselines`` as given (a sequence of keys) -> a tuple; a :class:`UsageError` for an unknown key or
    one named twice (each would be scored, and counted, twice)."""
    names = tuple(names)
    unknown = [b for b in names if b not in BASELINES]
    if unknown:
        raise UsageError(f"unknown baselines {unknown}; expected some of {tuple(BASELINES)}")
    twice = sorted({b for b in names if names.count(b) > 1})
    if twice:
        raise UsageError(f"--baselines names {', '.join(twice)} more than once; name each baseline once")
    return names


def fill_batch(sparse, method: str = "classical", **kwargs) -> np.ndarray:
    """Apply a baseline to each map of a (B, H, W, 1) batch -> (B, H, W, 1) float32.

    Args:
      sparse: (B, H, W, 1) depth in metres (numpy or any array convertible to it).
      method: a key of :data:`BASELINES` ("linear", "classical", "nearest", "mean_sparse").
      **kwargs: passed to the baseline (e.g. ``max_depth`` for "classical").
    """
    if method not in BASELINES:
        raise ValueError(f"unknown baseline {method!r}; choose from {sorted(BASELINES)}")
    a = np.asarray(sparse)
    if a.ndim != 4 or a.shape[-1] != 1:
        raise ValueError(f"sparse batch must have shape (B, H, W, 1), got {a.shape}")
    fn = BASELINES[method]
    out = []
    for i in range(a.shape[0]):
        try:
            out.append(fn(a[i], **kwargs))
        except ValueError as e:
            raise ValueError(f"batch item {i}: {e}") from e
    if not out:
        return np.zeros(a.shape, np.float32)
    return np.stack(out).astype(np.float32)
