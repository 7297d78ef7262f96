"""Box filter and channel-wise guided image filter (paper sec. 3.3, eq. 5; He et al. 2010).

``box_filter`` is O(r) per pixel (two separable window sums of width 2r + 1; for the
paper's r = 4 cheaper on CPU than O(1) cumulative sums, see ``_box_sum_axis``) with exact
normalisation at the borders: every output is the mean over the part of the
``(2r+1) x (2r+1)`` window that lies inside the image. The border counts come
from ``jnp.arange`` (a few H + W numbers), never from filtering a constant
ones image -- XLA would constant-fold that (seconds of compile time at
1216 x 352 x 64).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from prjax import portable


def _check(name, x):
    if np.ndim(x) != 4:
        raise ValueError(f"{name} must have rank 4 (B, H, W, C), got shape {np.shape(x)}")


def _check_radius(radius):
    if not isinstance(radius, (int, np.integer)) or isinstance(radius, bool) or radius < 0:
        raise ValueError(f"radius must be a non-negative Python int, got {radius!r}")


def _box_sum_axis(x, radius: int, axis: int):
    """Sum over ``[i - r, i + r]`` clipped to ``[0, n-1]`` along ``axis``.

    A ``lax.reduce_window`` sum of width 2r + 1 over the zero-padded line (2r + 1 adds per
    output). Not ``jnp.cumsum``: XLA:CPU lowers a cumulative sum as a reduce-window as long
    as the line, O(n) adds per output -- the guided filter at KITTI size (1216 x 352 x 64)
    took ~20 s that way instead of ~2 s (bench/RESULTS.md). No cancellation either (no
    running sums), so the lines need no centring.
    """
    if portable.enabled() and x.ndim == 4 and axis in (1, 2):
        return _box_sum_axis_conv(x, radius, axis)
    win = [1] * x.ndim
    win[axis] = 2 * radius + 1
    pads = [(0, 0)] * x.ndim
    pads[axis] = (radius, radius)
    return jax.lax.reduce_window(x, np.zeros((), x.dtype), jax.lax.add, tuple(win), (1,) * x.ndim, pads)


def _box_sum_axis_conv(x, radius: int, axis: int):
    """:func:`_box_sum_axis` of a (B, H, W, C) map along H (1) or W (2) as a depthwise convolution with a
    (2r + 1)-tap kernel of ones (the export form, prjax/portable.py: the converter turns a reduce_window sum
    into a 4-spatial-axis ONNX Conv that ONNX Runtime runs on its slow generic path)."""
    c = x.shape[-1]
    taps = 2 * radius + 1
    kernel = jnp.ones((taps, 1, 1, c) if axis == 1 else (1, taps, 1, c), x.dtype)
    pads = [(radius, radius), (0, 0)] if axis == 1 else [(0, 0), (radius, radius)]
    return jax.lax.conv_general_dilated(x, kernel, (1, 1), pads, dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                        feature_group_count=c)


def _box_mean_axis(x, radius: int, axis: int):
    n = x.shape[axis]
    s = _box_sum_axis(x, radius, axis)
    i = jnp.arange(n)
    count = (jnp.minimum(i + radius, n - 1) - jnp.maximum(i - radius, 0) + 1).astype(x.dtype)
    shape = [1] * x.ndim
    shape[axis] = n
    return s / count.reshape(shape)


def box_filter(x, radius: int):
    """Mean over the ``(2r+1)^2`` window clipped to the image, per channel; ``(B,H,W,C)``.

    Used for the window means of eq. 5 (the paper's "average pooling layer",
    with exact border normalisation). Computed in float32, returned in the
    input's floating dtype.
    """
    _check("x", x)
    _check_radius(radius)
    return _box_filter(jnp.asarray(x), int(radius))


@functools.partial(jax.jit, static_argnums=1)
def _box_filter(x, radius):
    out_dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.float32
    y = x.astype(jnp.float32)
    if radius == 0:
        return y.astype(out_dtype)
    y = _box_mean_axis(y, radius, axis=1)
    y = _box_mean_axis(y, radius, axis=2)
    return y.astype(out_dtype)


def guided_filter(guide, src, radius: int, eps: float):
    """Channel-wise guided filter (eq. 5; He et al. 2010, Alg. 1), ``(B,H,W,C)``.

    Channel ``p`` of ``src`` (the logits ``l_p``) is filtered with channel ``p``
    of ``guide`` (``I_guide,p``):
        a = cov(I, l) / (var(I) + eps),  b = mean(l) - a mean(I),
        l_refined = mean(a) * I + mean(b),
    all means over the clipped ``(2r+1)^2`` window. Differentiable in both
    inputs; computed in float32, returned in ``src``'s floating dtype.
    """
    _check("guide", guide)
    _check("src", src)
    _check_radius(radius)
    if np.shape(guide) != np.shape(src):
        raise ValueError(f"guide {np.shape(guide)} and src {np.shape(src)} must have the same shape")
    return _guided_filter(jnp.asarray(guide), jnp.asarray(src), int(radius), eps)


@functools.partial(jax.jit, static_argnums=2)
def _guided_filter(guide, src, radius, eps):
    out_dtype = src.dtype if jnp.issubdtype(src.dtype, jnp.floating) else jnp.float32
    i = jnp.asarray(guide, jnp.float32)
    p = src.astype(jnp.float32)
    box_filter = _box_filter
    mean_i = box_filter(i, radius)
    mean_p = box_filter(p, radius)
    var_i = jnp.maximum(box_filter(i * i, radius) - mean_i * mean_i, 0.0)  # >= 0 despite rounding
    cov_ip = box_filter(i * p, radius) - mean_i * mean_p
    a = cov_ip / (var_i + eps)
    b = mean_p - a * mean_i
    q = box_filter(a, radius) * i + box_filter(b, radius)
    return q.astype(out_dtype)
