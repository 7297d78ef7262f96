"""Depth planes and the Plane-Residual (PR) representation (paper sec. 3.1, eq. 1).

A depth ``x`` is written as ``(p, r)``: ``p`` the plane it lies closest to and
``r`` the residual normalised by the plane spacing,

    D(p, r) = d_p + r * d_step(p, r),
    d_step(p, r) = d_{p+1} - d_p  if r >= 0,   d_p - d_{p-1}  if r < 0.      (eq. 1)

Plane indices are 0-based here (the paper's plane 1 is index 0, plane D is
index D-1). Depth is in metres, ``0`` means "no measurement".

Validation: every function checks ranks, batch sizes and the number of planes
at trace time (static shapes) and raises ``ValueError``. Value checks (planes
strictly increasing, no NaN in the inputs) need concrete values, so they run
only when the argument is a concrete array (eager calls); under ``jit``/``vmap``
the arguments are tracers and these value checks are skipped -- the compiled
core trusts its inputs (docs/design.md, "Conventions"). Each public
function validates in Python, then calls a ``jax.jit``-compiled core (inlined
when called from inside another jit), so eager calls compile once per shape.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from prjax import portable

SETUPS = ("UR", "UA", "DR", "DA")

# A UR/DR range narrower than this (relative to its far end, per plane gap) is
# treated as degenerate, like a single valid depth: the planes would not be
# strictly increasing in float32.
_MIN_RELATIVE_GAP = 1e-5


# ----------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------
def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_no_nan(name: str, x) -> None:
    if _is_concrete(x):
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) or a.dtype == jnp.bfloat16:
            if np.isnan(a.astype(np.float32)).any():
                raise ValueError(f"{name} contains NaN")


def _check_map(name: str, x, channels: int | None = 1) -> None:
    shape = np.shape(x)
    if len(shape) != 4:
        raise ValueError(f"{name} must have rank 4 (B, H, W, C), got shape {shape}")
    if channels is not None and shape[-1] != channels:
        raise ValueError(f"{name} must have {channels} channel(s), got shape {shape}")


def _check_planes(planes, batch: int | None = None) -> None:
    shape = np.shape(planes)
    if len(shape) != 2:
        raise ValueError(f"planes must have rank 2 (B, D), got shape {shape}")
    if shape[1] < 2:
        raise ValueError(f"need at least 2 planes, got D={shape[1]}")
    if batch is not None and shape[0] != batch:
        raise ValueError(f"planes batch {shape[0]} does not match the map batch {batch}")
    _check_no_nan("planes", planes)
    if _is_concrete(planes):
        p = np.asarray(planes, dtype=np.float64)
        if not np.all(np.diff(p, axis=1) > 0):
            raise ValueError("planes must be strictly increasing along D")


# ----------------------------------------------------------------------------
# plane setups
# ----------------------------------------------------------------------------
def make_planes(sparse, num_planes: int, setup: str = "UR",
                min_depth: float = 0.1, max_depth: float = 10.0):
    """Per-sample plane depths ``(B, D)``, float32, strictly increasing (sec. 3.1).

    Setups (paper's plane-setup ablation):
      * ``"UR"`` uniform in depth between the min and max of the valid (> 0)
        sparse depths of each sample (default);
      * ``"UA"`` uniform in depth over the absolute range ``min_depth..max_depth``;
      * ``"DR"`` uniform in disparity 1/d over the per-sample sparse range;
      * ``"DA"`` uniform in disparity over ``min_depth..max_depth``.
    The end planes equal the range ends exactly.

    Fallback: a sample whose sparse input has fewer than two distinct valid
    depths (or a range too narrow, < 1e-5 x far end per plane gap, to give
    strictly increasing float32 planes) uses the absolute range
    ``min_depth..max_depth`` instead, so UR/DR never produce NaN or repeated
    planes. NaN in ``sparse`` raises ``ValueError`` on concrete input; under
    ``jit`` a NaN is simply not a valid (> 0) depth.
    """
    if setup not in SETUPS:
        raise ValueError(f"unknown plane setup {setup!r}; expected one of {SETUPS}")
    if not isinstance(num_planes, (int, np.integer)) or isinstance(num_planes, bool):
        raise ValueError(f"num_planes must be a Python int, got {num_planes!r}")
    if num_planes < 2:
        raise ValueError(f"need at least 2 planes, got num_planes={num_planes}")
    _check_map("sparse", sparse)
    if _is_concrete(min_depth) and _is_concrete(max_depth):
        lo_abs, hi_abs = float(min_depth), float(max_depth)
        if not (np.isfinite(lo_abs) and np.isfinite(hi_abs)) or not lo_abs < hi_abs:
            raise ValueError(f"need min_depth < max_depth, got {min_depth}, {max_depth}")
        if lo_abs < 0 or (setup in ("DR", "DA") and lo_abs <= 0):
            raise ValueError(f"min_depth must be > 0 (>= 0 for UR/UA), got {min_depth}")
    _check_no_nan("sparse", sparse)
    return _make_planes(jnp.asarray(sparse, jnp.float32), num_planes, setup,
                        jnp.asarray(min_depth, jnp.float32), jnp.asarray(max_depth, jnp.float32))


@functools.partial(jax.jit, static_argnums=(1, 2))
def _make_planes(sparse, num_planes, setup, min_depth, max_depth):
    b = sparse.shape[0]
    flat = sparse.reshape(b, -1)
    valid = flat > 0
    abs_lo = jnp.full((b,), min_depth, jnp.float32)
    abs_hi = jnp.full((b,), max_depth, jnp.float32)
    if setup in ("UR", "DR"):
        lo = jnp.min(jnp.where(valid, flat, jnp.inf), axis=1)
        hi = jnp.max(jnp.where(valid, flat, -jnp.inf), axis=1)
        ok = hi - lo > _MIN_RELATIVE_GAP * (num_planes - 1) * jnp.abs(hi)  # False for inf/-inf
        lo = jnp.where(ok, lo, abs_lo)
        hi = jnp.where(ok, hi, abs_hi)
    else:
        lo, hi = abs_lo, abs_hi

    t = jnp.linspace(0.0, 1.0, num_planes, dtype=jnp.float32)[None, :]
    lo_, hi_ = lo[:, None], hi[:, None]
    if setup in ("UR", "UA"):
        planes = lo_ * (1.0 - t) + hi_ * t
    else:
        disp = (1.0 / lo_) * (1.0 - t) + (1.0 / hi_) * t  # decreasing disparity
        planes = 1.0 / disp
    # exact ends (1/(1/x) and the affine form can be off by an ulp)
    planes = planes.at[:, 0].set(lo).at[:, -1].set(hi)
    return planes


# ----------------------------------------------------------------------------
# eq. 1
# ----------------------------------------------------------------------------
def _steps(planes):
    """Per-plane step above and below, (B, D) each; the end planes reuse their one neighbour step."""
    diff = planes[:, 1:] - planes[:, :-1]
    above = jnp.concatenate([diff, diff[:, -1:]], axis=1)  # d_{p+1}-d_p ; last: d_D - d_{D-1}
    below = jnp.concatenate([diff[:, :1], diff], axis=1)   # d_p-d_{p-1} ; first: d_2 - d_1
    return above, below


def _gather(table, index):
    """table (B, D), index (B, H, W, 1) int -> (B, H, W, 1)."""
    b = jnp.arange(table.shape[0])[:, None, None, None]
    return table[b, index]


def d_step(plane_index, residual, planes):
    """``d_step(p, r)`` of eq. 1: ``d_{p+1} - d_p`` for r >= 0, ``d_p - d_{p-1}`` for r < 0.

    Edge planes use the one neighbour step that exists: the first plane with
    r < 0 uses ``d_2 - d_1`` and the last plane with r >= 0 uses
    ``d_D - d_{D-1}`` (so a prediction may extrapolate beyond the end planes).
    Indices outside ``[0, D-1]`` are clipped.
    """
    _check_map("plane_index", plane_index)
    _check_map("residual", residual)
    _check_planes(planes, np.shape(plane_index)[0])
    return _d_step(jnp.asarray(plane_index), jnp.asarray(residual), jnp.asarray(planes, jnp.float32))


@jax.jit
def _d_step(plane_index, residual, planes):
    d = planes.shape[1]
    idx = jnp.clip(plane_index.astype(jnp.int32), 0, d - 1)
    above, below = _steps(planes)
    return jnp.where(residual >= 0, _gather(above, idx), _gather(below, idx))


def encode(depth, planes):
    """Depth ``(B,H,W,1)`` -> ``(plane_index int32, residual float32)`` (eq. 1).

    ``p`` is the plane whose cell ``[d_p - step_below/2, d_p + step_above/2)``
    holds the depth (the nearest plane when the spacing is uniform; for DR/DA
    the cells follow the per-plane ``d_step`` convention), and
    ``r = (depth - d_p) / d_step(p, r)`` lies in ``[-0.5, 0.5)``; the first
    plane only takes ``r >= 0`` and the last only ``r <= 0``. Depths outside
    ``[d_1, d_D]`` are clipped to that range first, i.e. they go to the end
    plane with residual ``0`` (so the far/near excess is lost). Invalid depth
    (``<= 0``) encodes to ``(0, 0.0)`` -- callers mask those pixels.
    ``decode(*encode(x), planes) == x`` up to float32 rounding for x in range.
    """
    _check_map("depth", depth)
    _check_planes(planes, np.shape(depth)[0])
    _check_no_nan("depth", depth)
    return _encode(jnp.asarray(depth, jnp.float32), jnp.asarray(planes, jnp.float32))


@jax.jit
def _encode(depth, planes):
    valid = depth > 0
    x = jnp.clip(depth, planes[:, 0, None, None, None], planes[:, -1, None, None, None])

    mid = 0.5 * (planes[:, :-1] + planes[:, 1:])  # (B, D-1) cell boundaries
    # number of boundaries at or below x
    if portable.enabled():   # export (ONNX): D - 1 comparisons, no search loop (prjax/portable.py)
        idx = jnp.sum((mid[:, None, None, :] <= x).astype(jnp.int32), axis=-1, keepdims=True)
    else:                    # binary search, O(log D) per pixel
        b = depth.shape[0]
        idx = jax.vmap(lambda m, v: jnp.searchsorted(m, v, side="right"))(mid, x.reshape(b, -1))
        idx = idx.reshape(depth.shape).astype(jnp.int32)  # in [0, D-1]

    above, below = _steps(planes)
    dp = _gather(planes, idx)
    diff = x - dp
    step = jnp.where(diff >= 0, _gather(above, idx), _gather(below, idx))
    r = diff / step
    # keep the documented bounds against rounding at the cell edges
    r = jnp.clip(r, -0.5, np.nextafter(np.float32(0.5), np.float32(0)))
    r = jnp.where(idx == 0, jnp.maximum(r, 0.0), r)
    r = jnp.where(idx == planes.shape[1] - 1, jnp.minimum(r, 0.0), r)

    idx = jnp.where(valid, idx, 0)
    r = jnp.where(valid, r, 0.0)
    return idx, r


def decode(plane_index, residual, planes, valid=None):
    """``(p, r)`` -> depth ``d_p + r * d_step(p, r)`` (eq. 1), ``(B,H,W,1)`` float32.

    ``valid`` (optional, bool ``(B,H,W,1)``) zeroes the output where False, so
    invalid pixels decode back to ``0`` (``encode`` maps them to ``(0, 0)``,
    which on its own would decode to ``d_1``).
    """
    _check_map("plane_index", plane_index)
    _check_map("residual", residual)
    _check_planes(planes, np.shape(plane_index)[0])
    if valid is not None and np.shape(valid) != np.shape(plane_index):
        raise ValueError(f"valid {np.shape(valid)} must match plane_index {np.shape(plane_index)}")
    out = _decode(jnp.asarray(plane_index), jnp.asarray(residual, jnp.float32),
                  jnp.asarray(planes, jnp.float32))
    if valid is not None:
        out = jnp.where(valid, out, 0.0)
    return out


@jax.jit
def _decode(plane_index, residual, planes):
    d = planes.shape[1]
    idx = jnp.clip(plane_index.astype(jnp.int32), 0, d - 1)
    return _gather(planes, idx) + residual * _d_step(idx, residual, planes)


def sparse_to_inputs(sparse, planes):
    """Sparse depth -> network PR inputs (sec. 3.2).

    Returns ``plane_mask`` ``(B,H,W,D)`` float32, the one-hot plane of each
    valid (> 0) sparse point and all zeros elsewhere, and ``residual_map``
    ``(B,H,W,1)``, the residual of each valid point and 0 elsewhere.
    """
    idx, r = encode(sparse, planes)
    return _to_inputs(jnp.asarray(sparse, jnp.float32), idx, r, np.shape(planes)[1])


@functools.partial(jax.jit, static_argnums=3)
def _to_inputs(sparse, idx, r, d):
    valid = sparse > 0
    mask = jax.nn.one_hot(idx[..., 0], d, dtype=jnp.float32) * valid.astype(jnp.float32)
    return mask, jnp.where(valid, r, 0.0)
