"""Forms of the guided filter's clipped box mean at KITTI size (1, 352, 1216, 64), forward (and --grad backward).

    python bench/box_micro.py [--shape 1 352 1216 64] [--reps 3] [--grad]

cumsum: the phase-1 prjax.guided_filter (separable windowed cumulative sums, centred lines);
        XLA:CPU runs jnp.cumsum as a reduce-window as long as the axis (slow; with --grad at
        KITTI size it did not finish in 10 min under load);
window: separable lax.reduce_window sums (2r+1 adds per axis), same border counts;
prjax:  prjax.guided_filter._box_filter as it is now (the window form).
Prints one line per form: median / min seconds (round-robin), max |diff| vs cumsum.
"""
import argparse
import statistics
import time

import jax
import jax.numpy as jnp
from jax import lax

from prjax import guided_filter as gf


def box_cumsum(x, r):
    def axis_mean(y, axis):
        n = y.shape[axis]
        m = jnp.mean(y, axis=axis, keepdims=True)
        c = jnp.cumsum(y - m, axis=axis)
        zshape = list(y.shape)
        zshape[axis] = r + 1
        last = lax.slice_in_dim(c, n - 1, n, axis=axis)
        cp = jnp.concatenate([jnp.zeros(zshape, y.dtype), c] + [last] * r, axis=axis)
        s = lax.slice_in_dim(cp, 2 * r + 1, 2 * r + 1 + n, axis=axis) - lax.slice_in_dim(cp, 0, n, axis=axis)
        i = jnp.arange(n)
        cnt = (jnp.minimum(i + r, n - 1) - jnp.maximum(i - r, 0) + 1).astype(y.dtype)
        shape = [1] * 4
        shape[axis] = n
        return s / cnt.reshape(shape) + m
    return axis_mean(axis_mean(x.astype(jnp.float32), 1), 2)


def box_window(x, r):
    def axis_mean(y, axis):
        n = y.shape[axis]
        win = [1] * 4
        win[axis] = 2 * r + 1
        pads = [(0, 0)] * 4
        pads[axis] = (r, r)
        s = lax.reduce_window(y, 0.0, lax.add, tuple(win), (1,) * 4, pads)
        i = jnp.arange(n)
        cnt = (jnp.minimum(i + r, n - 1) - jnp.maximum(i - r, 0) + 1).astype(y.dtype)
        shape = [1] * 4
        shape[axis] = n
        return s / cnt.reshape(shape)
    return axis_mean(axis_mean(x.astype(jnp.float32), 1), 2)


def guided(box, guide, src, r=4, eps=1e-2):
    mean_i, mean_p = box(guide, r), box(src, r)
    var = jnp.maximum(box(guide * guide, r) - mean_i * mean_i, 0.0)
    cov = box(guide * src, r) - mean_i * mean_p
    a = cov / (var + eps)
    b = mean_p - a * mean_i
    return box(a, r) * guide + box(b, r)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shape", type=int, nargs=4, default=[1, 352, 1216, 64])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--grad", action="store_true", help="also time forward+backward")
    a = ap.parse_args()
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    g = jax.random.normal(k1, a.shape)
    p = jax.random.normal(k2, a.shape)
    forms = {"cumsum": box_cumsum, "window": box_window, "prjax": gf._box_filter}
    fns = {}
    for name, box in forms.items():
        fns[name + " fwd"] = jax.jit(lambda g, p, box=box: guided(box, g, p))
        if a.grad:
            fns[name + " fwd+bwd"] = jax.jit(jax.grad(lambda g, p, box=box: jnp.sum(guided(box, g, p) ** 2), (0, 1)))
    out = {n: jax.block_until_ready(f(g, p)) for n, f in fns.items()}
    times = {n: [] for n in fns}
    for _ in range(a.reps):
        for n, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(g, p))
            times[n].append(time.perf_counter() - t0)
    for n in fns:
        ref = out["cumsum" + n[n.index(" "):]]
        diff = max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree.leaves(out[n]), jax.tree.leaves(ref)))
        print(f"{n:16s} median {statistics.median(times[n]):.3f} s  min {min(times[n]):.3f} s  max|diff| {diff:.2e}")


if __name__ == "__main__":
    main()
