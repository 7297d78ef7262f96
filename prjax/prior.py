"""A learning-free dense depth prior computed inside the network (prjax's addition, not in the paper).

The paper feeds PR-Net the sparse points only (sec. 3.2: a one-hot plane mask and a residual
map, zero between the points). Between points that are ~8 pixels apart in training and ~25
pixels apart at 640x480 with 500 points, the first layers then see almost nothing, and how far
the network has to propagate a measurement depends on the resolution and the density it was
trained at - which is why a network trained at one density fails at another
(``pretrained/REPORT.md``). ``config.model.prior = "pyramid"`` adds a third input: a dense
depth map interpolated from the sparse points by normalised convolution over an image pyramid
("push-pull"), in PR form, so the network starts from an interpolation at any density and
learns the corrections (edges from the RGB image, surfaces between the points).

Push-pull (for each sample; pure JAX, one pass over ``levels`` pyramid levels):

    push:  v_0 = sparse * valid,  w_0 = valid;   v_{l+1}, w_{l+1} = 2x2 sums of v_l, w_l
    pull:  e_L = v_L / w_L;   e_l = a_l * v_l / w_l + (1 - a_l) * up(e_{l+1}),  a_l = min(1, w_l)

``up`` is bilinear. Every pixel takes the mean of the points in the finest pyramid cell that
holds one, blended smoothly across cells; measured pixels keep their value exactly. ``support``
is the level that value came from, divided by :data:`SUPPORT_SCALE` (0 at a measured pixel;
log2 of the distance to the points, roughly): it tells the network how far it is from data.
A sample without any valid point gives a prior of 0 (no measurement) and support 1.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

PRIORS = ("none", "pyramid")
SUPPORT_SCALE = 8.0


def _sum2x2(x):
    """(B, H, W, C) -> (B, ceil(H/2), ceil(W/2), C): sums of 2x2 cells (zero padding at odd edges)."""
    b, h, w, c = x.shape
    x = jnp.pad(x, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
    return x.reshape(b, x.shape[1] // 2, 2, x.shape[2] // 2, 2, c).sum(axis=(2, 4))


def _up(x, shape):
    return jax.image.resize(x, (x.shape[0], shape[0], shape[1], x.shape[3]), method="linear")


def num_levels(height: int, width: int) -> int:
    """Pyramid levels until the coarsest level is one cell."""
    n, s = 0, max(int(height), int(width))
    while s > 1:
        s = (s + 1) // 2
        n += 1
    return n


def pyramid_fill(sparse):
    """Dense prior ``(B, H, W, 1)`` metres and its support ``(B, H, W, 1)`` from sparse depth (0 = none).

    Values lie within [min, max] of each sample's valid points (convex combinations); measured
    pixels are returned exactly.
    """
    sparse = sparse.astype(jnp.float32)
    valid = (sparse > 0).astype(jnp.float32)
    v, w = [sparse * valid], [valid]
    for _ in range(num_levels(sparse.shape[1], sparse.shape[2])):
        v.append(_sum2x2(v[-1]))
        w.append(_sum2x2(w[-1]))
    est = v[-1] / jnp.maximum(w[-1], 1e-12)
    support = jnp.where(w[-1] > 0, float(len(v) - 1), SUPPORT_SCALE)     # no point at all: support 1
    for level in range(len(v) - 2, -1, -1):
        shape = v[level].shape[1:3]
        a = jnp.minimum(w[level], 1.0)
        mean = v[level] / jnp.maximum(w[level], 1e-12)
        est = a * mean + (1.0 - a) * _up(est, shape)
        support = jnp.where(w[level] > 0, float(level), _up(support, shape))
    est = jnp.where(valid > 0, sparse, est)
    return est, jnp.minimum(support / SUPPORT_SCALE, 1.0)
