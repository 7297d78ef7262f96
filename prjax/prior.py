"""A learning-free dense depth prior computed inside the network (prjax's addition, not in the paper).

The paper feeds PR-Net the sparse points only (sec. 3.2: a one-hot plane mask and a residual
map, zero between the points). Between points that are ~8 pixels apart in training and ~25
pixels apart at 640x480 with 500 points, the first layers then see almost nothing, and how far
the network has to propagate a measurement depends on the resolution and the density it was
trained at - which is why a network trained at one density fails at another
(``pretrained/RESEARCH.md``). ``config.model.prior = "pyramid"`` adds a third input: a dense
depth map interpolated from the sparse points over an image pyramid, in PR form, so the network
starts from an interpolation at any density and learns the corrections.

The interpolation is a first-order push-pull (normalised convolution on a pyramid, with a
local plane instead of a local mean; pure JAX, O(pixels)):

* push: per pyramid cell, the weighted moments of the points it covers - count ``w``,
  ``sum z``, ``sum x``, ``sum y``, ``sum x^2``, ``sum xy``, ``sum y^2``, ``sum xz``, ``sum yz``
  (pixel coordinates of the full image) - carried down the pyramid by a separable [1 3 3 1]
  filter with stride 2 (smoother than 2x2 sums);
* fit: in each cell a plane ``z = c0 + bx x + by y`` by least squares on its moments, with a
  ridge on the slopes (``RIDGE * cell_size^2 / w``) and slopes 0 below ``MIN_POINTS`` points;
* pull: from the coarsest level down, each cell's plane parameters are blended with the
  parent's, bilinearly upsampled, by ``a = min(1, w)``; the finest level's plane is evaluated
  at every pixel, measured pixels keep their value exactly, and the result is clipped to the
  range of the sample's points.

On the shared NYU frames with 500 points this is 5-10 % above linear (Delaunay) interpolation's
RMSE, and 3-5 % below the zeroth-order push-pull (``pretrained/RESEARCH.md``). ``support`` is the
pyramid level whose cell first held a point, divided by :data:`SUPPORT_SCALE` (0 at a measured
pixel; roughly log2 of the distance to the points): it tells the network how far it is from
data. A sample without any valid point gives a prior of 0 (no measurement) and support 1.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

PRIORS = ("none", "pyramid")
SUPPORT_SCALE = 8.0
RIDGE = 0.03          # slope ridge, relative to the squared cell size per point
MIN_POINTS = 3.0      # fewer (weighted) points in a cell: a flat plane (slopes 0)
_KERNEL = np.array([1.0, 3.0, 3.0, 1.0], np.float32) / 4.0   # sums to 2 per axis: a 2x2 cell's mass


def _down(x):
    """(B, H, W, C) -> (B, ceil(H/2), ceil(W/2), C): the separable [1 3 3 1]/4 filter, stride 2."""
    c = x.shape[-1]
    k = jnp.asarray(_KERNEL)
    ky = jnp.broadcast_to(k[:, None, None, None], (4, 1, 1, c))
    kx = jnp.broadcast_to(k[None, :, None, None], (1, 4, 1, c))
    pads = [((1, 1 + x.shape[1] % 2), (0, 0)), ((0, 0), (1, 1 + x.shape[2] % 2))]
    for kern, stride, pad in ((ky, (2, 1), pads[0]), (kx, (1, 2), pads[1])):
        x = jax.lax.conv_general_dilated(x, kern, stride, pad, dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                         feature_group_count=c)
    return x


def _up(x, shape):
    return jax.image.resize(x, (x.shape[0], shape[0], shape[1], x.shape[3]), method="linear")


def num_levels(height: int, width: int) -> int:
    """Pyramid levels until the coarsest level is one cell."""
    n, s = 0, max(int(height), int(width))
    while s > 1:
        s = (s + 1) // 2
        n += 1
    return n


def _plane(m, level: int):
    """Least-squares plane (c0, bx, by) of each cell from its moments (B, h, w, 9)."""
    w, wz, wx, wy, wxx, wxy, wyy, wxz, wyz = (m[..., i] for i in range(9))
    ws = jnp.maximum(w, 1e-12)
    mx, my, mz = wx / ws, wy / ws, wz / ws
    reg = RIDGE * float(2 ** level) ** 2 / ws
    a11, a12, a22 = wxx / ws - mx * mx + reg, wxy / ws - mx * my, wyy / ws - my * my + reg
    cxz, cyz = wxz / ws - mx * mz, wyz / ws - my * mz
    det = jnp.maximum(a11 * a22 - a12 * a12, 1e-12)
    ok = w >= MIN_POINTS
    bx = jnp.where(ok, (a22 * cxz - a12 * cyz) / det, 0.0)
    by = jnp.where(ok, (a11 * cyz - a12 * cxz) / det, 0.0)
    return jnp.stack([mz - bx * mx - by * my, bx, by], axis=-1), w[..., None]


def pyramid_fill(sparse):
    """Dense prior ``(B, H, W, 1)`` metres and its support ``(B, H, W, 1)`` from sparse depth (0 = none).

    Values lie within [min, max] of each sample's valid points; measured pixels are returned exactly.
    """
    sparse = sparse.astype(jnp.float32)
    b, h, w, _ = sparse.shape
    valid = (sparse > 0).astype(jnp.float32)
    yy, xx = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij")
    x, y, z = xx[None, ..., None], yy[None, ..., None], sparse
    moments = [jnp.concatenate([valid, valid * z, valid * x, valid * y, valid * x * x, valid * x * y,
                                valid * y * y, valid * x * z, valid * y * z], axis=-1)]
    for _ in range(num_levels(h, w)):
        moments.append(_down(moments[-1]))
    top = len(moments) - 1
    params, wt = _plane(moments[top], top)
    params = jnp.where(wt > 0, params, 0.0)
    support = jnp.where(wt > 0, float(top), SUPPORT_SCALE)        # no point at all: support 1
    for level in range(top - 1, -1, -1):
        shape = moments[level].shape[1:3]
        p, wt = _plane(moments[level], level)
        a = jnp.minimum(wt, 1.0)
        params = a * jnp.where(wt > 0, p, 0.0) + (1.0 - a) * _up(params, shape)
        support = jnp.where(wt > 0, float(level), _up(support, shape))
    est = params[..., 0:1] + params[..., 1:2] * x + params[..., 2:3] * y
    any_point = jnp.max(valid, axis=(1, 2, 3), keepdims=True) > 0
    lo = jnp.min(jnp.where(valid > 0, sparse, jnp.inf), axis=(1, 2, 3), keepdims=True)
    hi = jnp.max(jnp.where(valid > 0, sparse, -jnp.inf), axis=(1, 2, 3), keepdims=True)
    est = jnp.where(any_point, jnp.clip(est, lo, hi), 0.0)
    est = jnp.where(valid > 0, sparse, est)
    return est, jnp.minimum(support / SUPPORT_SCALE, 1.0)
