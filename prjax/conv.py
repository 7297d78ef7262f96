"""2-D convolution written as shifted matrix products, with a hand-written VJP.

Why: on XLA:CPU ``lax.conv_general_dilated`` is fine forward and for the input
gradient in float32, but its *weight* gradient runs at a fraction of the
machine's matmul speed, and bfloat16 convolutions do not use the bf16 dot
kernels at all. Plain ``(M, K) @ (K, N)`` dots with bf16 operands and float32
accumulation (``preferred_element_type=float32``) do. This module computes the
same linear map as ``lax.conv_general_dilated`` (NHWC input, HWIO kernel,
explicit padding, any stride) as a sum of such dots, and its two adjoints
(input and weight gradients) likewise, tied together with ``jax.custom_vjp``.
Everything is pure ``jax.numpy``/``lax``: it runs on any backend; which
formulation is used is a static argument chosen by the caller (config), never a
platform test inside a compiled step.

The formulation ("wide grid"): pad the input, split it into ``stride**2``
phases ``P[a, b] = xp[:, a::s, b::s]`` of size (Hq, Wq) and flatten each phase
(batch included) to rows ``r = (b * Hq + h) * Wq + w``. Kernel tap (i, j) then
reads phase (i % s, j % s) at the constant row offset
``off = (i // s) * Wq + j // s``, so

    y_wide[r] = sum_taps P[tap phase][r + off] @ kernel[i, j]        (R, N)

and the output is ``y_wide`` reshaped to (B, Hq, Wq, N) and cropped to
(Ho, Wo). Rows of the wide grid outside the crop are wasted work (a few per
cent at the network's sizes). The adjoints are the same sums with the shift
negated (input gradient, ``kernel[i, j].T``) or with the contraction over the
rows (weight gradient). Taps can be grouped: one dot per tap ("tap"), per
kernel row ("row", K = kw * C) or all at once (im2col, "all").

``conv2d`` is the drop-in function; :class:`Conv` is a Flax module with the
parameter layout of ``nn.Conv`` (``kernel`` (kh, kw, Cin, Cout), optional
``bias`` (Cout,)), and :func:`conv_transpose2d` the adjoint map (torch's
``ConvTranspose2d`` semantics) built from the same pieces.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple, Optional, Sequence, Tuple, Union

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

Dtype = Any
Padding = Union[None, int, str, Sequence[Tuple[int, int]]]

_DN = ("NHWC", "HWIO", "NHWC")


# --------------------------------------------------------------------------- options

@dataclasses.dataclass(frozen=True)
class ConvImpl:
    """Which formulation computes each of the three linear maps (static, hashable).

    fwd / dx: "xla" (lax.conv_general_dilated and its autodiff transpose),
              "tap" | "row" | "all" (shifted matmuls grouped per tap / kernel row / im2col);
              dx also "xla_s2d": for stride > 1 and kernel > stride, XLA's transpose of the
              space-to-depth rewrite (a stride-1 conv: no dilated-input convolution), else "xla".
    dw:       "xla"; "xla_b2" / "xla_b4": XLA's weight-gradient convolution on 2 / 4 batch chunks,
              summed (independent ops the runtime can run on different cores); or
              "<layout>_<group>" with layout "dg" (dot_general contracting the
              row axis of both operands) or "t" (operand transposed explicitly to
              (K, rows) so the dot is in the (M, K) @ (K, N) layout), group as above.
    wt_barrier: put an optimization_barrier on explicitly transposed operands so XLA
              cannot fold the transpose back into the dot's dimension numbers.
    s2d:      rewrite a stride-s convolution as a stride-1 one on the space-to-depth input
              (s*s*Cin channels, kernel zero-padded to a multiple of s and rearranged), see
              :func:`space_to_depth_conv`; the three maps are then stride-1 ones.
    """
    fwd: str = "xla"
    dx: str = "xla"
    dw: str = "t_row"
    wt_barrier: bool = True
    s2d: bool = False

    def __post_init__(self):
        groups = ("tap", "row", "all")
        if self.fwd not in ("xla",) + groups:
            raise ValueError(f"ConvImpl.fwd must be 'xla' or one of {groups}, got {self.fwd!r}")
        if self.dx not in ("xla", "xla_s2d") + groups:
            raise ValueError(f"ConvImpl.dx must be 'xla' or one of {groups}, got {self.dx!r}")
        ok = ("xla", "xla_b2", "xla_b4") + tuple(f"{l}_{g}" for l in ("dg", "t") for g in groups)
        if self.dw not in ok:
            raise ValueError(f"ConvImpl.dw must be one of {ok}, got {self.dw!r}")


XLA = ConvImpl("xla", "xla", "xla")
# Defaults from bench/RESULTS.md (2-core AVX-512 CPU, see there): XLA's own forward and weight
# gradient, the stride-1 (space-to-depth) rewrite for the input gradient of strided convs with
# k > stride. The split weight gradient ("xla_b4") wins in isolation but loses in the full step.
DEFAULT_IMPL = {
    "float32": ConvImpl(fwd="xla", dx="xla_s2d", dw="xla"),
    "bfloat16": ConvImpl(fwd="xla", dx="xla_s2d", dw="xla"),
}
SPLIT_MIN_ROWS = 2048     # "xla_bN" uses at most (batch * Ho * Wo) // SPLIT_MIN_ROWS chunks (small maps: no split)


def default_impl(compute_dtype) -> ConvImpl:
    return DEFAULT_IMPL.get(jnp.dtype(compute_dtype).name, DEFAULT_IMPL["float32"])


# --------------------------------------------------------------------------- geometry

def torch_padding(kh: int, kw: int) -> Tuple[Tuple[int, int], Tuple[int, int]]:
    """torch's ``padding=k // 2`` on both sides of both axes."""
    return ((kh // 2, kh // 2), (kw // 2, kw // 2))


def normalize_padding(padding: Padding, in_hw, kernel_hw, stride: int):
    kh, kw = kernel_hw
    if padding is None:
        return torch_padding(kh, kw)
    if isinstance(padding, str):
        if padding.upper() not in ("SAME", "VALID"):
            raise ValueError(f"padding string must be 'SAME' or 'VALID', got {padding!r}")
        pads = lax.padtype_to_pads(in_hw, kernel_hw, (stride, stride), padding.upper())
        return tuple((int(a), int(b)) for a, b in pads)
    if isinstance(padding, (int, np.integer)):
        return ((int(padding),) * 2, (int(padding),) * 2)
    pads = tuple((int(a), int(b)) for a, b in padding)
    if len(pads) != 2:
        raise ValueError(f"padding must be two (lo, hi) pairs, got {padding!r}")
    return pads


class _Geom(NamedTuple):
    b: int
    h: int
    w: int
    c: int
    n: int
    kh: int
    kw: int
    s: int
    pads: Tuple[Tuple[int, int], Tuple[int, int]]
    ho: int
    wo: int
    hq: int
    wq: int
    taps: Tuple[Tuple[int, int, int, int], ...]      # (i, j, phase index a * s + b, row offset)
    phases: Tuple[int, ...]                          # phase indices used by some tap
    maxoff: int

    @property
    def rows(self) -> int:
        return self.b * self.hq * self.wq


def _geometry(x_shape, k_shape, stride: int, pads) -> _Geom:
    if len(x_shape) != 4 or len(k_shape) != 4:
        raise ValueError(f"conv2d: x must be NHWC and kernel HWIO, got {x_shape} and {k_shape}")
    b, h, w, c = x_shape
    kh, kw, kc, n = k_shape
    if kc != c:
        raise ValueError(f"conv2d: kernel {k_shape} has Cin = {kc} but x {x_shape} has C = {c}")
    s = int(stride)
    if s < 1:
        raise ValueError(f"conv2d: stride must be >= 1, got {stride}")
    (pt, pb), (pl, pr) = pads
    if min(pt, pb, pl, pr) < 0:
        raise ValueError(f"conv2d: negative padding {pads} not supported")
    ho = (h + pt + pb - kh) // s + 1
    wo = (w + pl + pr - kw) // s + 1
    if ho < 1 or wo < 1:
        raise ValueError(f"conv2d: empty output for x {x_shape}, kernel {k_shape}, stride {s}, padding {pads}")
    hq = max(-(-(h + pt + pb) // s), ho + (kh - 1) // s)
    wq = max(-(-(w + pl + pr) // s), wo + (kw - 1) // s)
    taps = tuple((i, j, (i % s) * s + (j % s), (i // s) * wq + (j // s)) for i in range(kh) for j in range(kw))
    phases = tuple(sorted({t[2] for t in taps}))
    maxoff = max(t[3] for t in taps)
    return _Geom(b, h, w, c, n, kh, kw, s, pads, ho, wo, hq, wq, taps, phases, maxoff)


def _groups(g: _Geom, group: str, taps=None):
    """Split taps into the groups concatenated along K for one dot each."""
    taps = g.taps if taps is None else taps
    if group == "tap":
        return [[t] for t in taps]
    if group == "row":
        rows = {}
        for t in taps:
            rows.setdefault(t[0], []).append(t)
        return list(rows.values())
    return [list(taps)]


def _phases(x, g: _Geom, front: int = 0, back: int = 0):
    """Flattened phases of the padded input: dict phase -> (front + rows + back, C)."""
    (pt, _), (pl, _) = g.pads
    s = g.s
    xp = jnp.pad(x, ((0, 0), (pt, s * g.hq - g.h - pt), (pl, s * g.wq - g.w - pl), (0, 0)))
    out = {}
    for p in g.phases:
        a, bb = divmod(p, s)
        ph = xp if s == 1 else xp[:, a::s, bb::s]
        ph = ph.reshape(g.rows, g.c)
        if front or back:
            ph = jnp.pad(ph, ((front, back), (0, 0)))
        out[p] = ph
    return out


def _unphases(dps, g: _Geom, dtype):
    """Adjoint of :func:`_phases` (front/back = 0): dict phase -> (rows, C) to dx (B, H, W, C)."""
    s = g.s
    (pt, _), (pl, _) = g.pads
    zeros = None
    maps = []
    for p in range(s * s):
        if p in dps:
            maps.append(dps[p].reshape(g.b, g.hq, g.wq, g.c))
        else:
            if zeros is None:
                zeros = jnp.zeros((g.b, g.hq, g.wq, g.c), dtype)
            maps.append(zeros)
    if s == 1:
        full = maps[0]
    else:
        full = jnp.stack([jnp.stack(maps[a * s:(a + 1) * s], axis=3) for a in range(s)], axis=2)
        full = full.reshape(g.b, s * g.hq, s * g.wq, g.c)
    return full[:, pt:pt + g.h, pl:pl + g.w]


def _dot(a, b):
    """(M, K) @ (K, N) with float32 accumulation and result."""
    return lax.dot_general(a, b, (((1,), (0,)), ((), ())), preferred_element_type=jnp.float32)


def _dot_t(a, b):
    """a.T @ b for a (R, K), b (R, N): contraction over the row axis of both."""
    return lax.dot_general(a, b, (((0,), (0,)), ((), ())), preferred_element_type=jnp.float32)


def _materialize(x, barrier: bool):
    return lax.optimization_barrier(x) if barrier else x


def _concat(parts, axis):
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=axis)


# --------------------------------------------------------------------------- the three maps

def _xla_conv(x, k, g: _Geom, cd):
    return lax.conv_general_dilated(x.astype(cd), k.astype(cd), (g.s, g.s), g.pads, dimension_numbers=_DN,
                                    preferred_element_type=jnp.float32)


def _fwd_mm(x, k, g: _Geom, group: str):
    """y (B, Ho, Wo, N) float32 from x, k already in the compute dtype."""
    ph = _phases(x, g, back=g.maxoff)
    r = g.rows
    acc = None
    for grp in _groups(g, group):
        lhs = _concat([lax.slice_in_dim(ph[p], off, off + r, axis=0) for (_, _, p, off) in grp], 1)
        rhs = _concat([k[i, j] for (i, j, _, _) in grp], 0)
        y = _dot(lhs, rhs)
        acc = y if acc is None else acc + y
    return acc.reshape(g.b, g.hq, g.wq, g.n)[:, :g.ho, :g.wo]


def _wide(gy, g: _Geom, front: int = 0):
    """Output cotangent embedded in the wide grid, flattened: (front + rows, N), zeros outside the crop."""
    gz = jnp.pad(gy, ((0, 0), (0, g.hq - g.ho), (0, g.wq - g.wo), (0, 0))).reshape(g.rows, g.n)
    return jnp.pad(gz, ((front, 0), (0, 0))) if front else gz


def _dx_mm(gy, k, g: _Geom, group: str, barrier: bool):
    """dx (B, H, W, C) float32 from gy (B, Ho, Wo, N), k in the compute dtype."""
    gzp = _wide(gy, g, front=g.maxoff)
    kt = _materialize(jnp.transpose(k, (0, 1, 3, 2)), barrier)      # (kh, kw, N, C)
    r = g.rows
    dps = {}
    for p in g.phases:
        acc = None
        for grp in _groups(g, group, [t for t in g.taps if t[2] == p]):
            lhs = _concat([lax.slice_in_dim(gzp, g.maxoff - off, g.maxoff - off + r, axis=0)
                           for (_, _, _, off) in grp], 1)
            rhs = _concat([kt[i, j] for (i, j, _, _) in grp], 0)
            y = _dot(lhs, rhs)
            acc = y if acc is None else acc + y
        dps[p] = acc
    return _unphases(dps, g, jnp.float32)


def _dw_mm(x, gy, g: _Geom, mode: str, barrier: bool):
    """dk (kh, kw, C, N) float32 from x, gy in the compute dtype."""
    layout, group = mode.split("_")
    gz = _wide(gy, g)
    r = g.rows
    ph = _phases(x, g, back=g.maxoff)
    if layout == "t":
        ph = {p: _materialize(v.T, barrier) for p, v in ph.items()}     # (C, rows + maxoff)
    out = {}
    for grp in _groups(g, group):
        if layout == "t":
            lhs = _concat([lax.slice_in_dim(ph[p], off, off + r, axis=1) for (_, _, p, off) in grp], 0)
            y = _dot(lhs, gz)                                             # (len(grp) * C, N)
        else:
            lhs = _concat([lax.slice_in_dim(ph[p], off, off + r, axis=0) for (_, _, p, off) in grp], 1)
            y = _dot_t(lhs, gz)
        for q, (i, j, _, _) in enumerate(grp):
            out[(i, j)] = y[q * g.c:(q + 1) * g.c]
    return jnp.stack([jnp.stack([out[(i, j)] for j in range(g.kw)]) for i in range(g.kh)])


def _dw_xla_split(x, k, gy, g: _Geom, cd, chunks: int):
    """Sum of XLA weight gradients over batch chunks (exact: the weight gradient is a sum over the batch)."""
    chunks = max(1, min(chunks, g.b, (g.b * g.ho * g.wo) // SPLIT_MIN_ROWS))
    bounds = np.linspace(0, g.b, chunks + 1).round().astype(int)
    acc = None
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        _, vjp = jax.vjp(lambda kk: _xla_conv(x[lo:hi], kk, g, cd), k)
        dw = vjp(gy[lo:hi].astype(jnp.float32))[0].astype(jnp.float32)
        acc = dw if acc is None else acc + dw
    return acc


# --------------------------------------------------------------------------- custom_vjp core

@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4, 5))
def _conv(x, k, stride, pads, cd, impl):
    return _conv_fwd(x, k, stride, pads, cd, impl)[0]


def _conv_fwd(x, k, stride, pads, cd, impl):
    g = _geometry(x.shape, k.shape, stride, pads)
    xc, kc = x.astype(cd), k.astype(cd)
    if impl.fwd == "xla":
        y = _xla_conv(xc, kc, g, cd)
    else:
        y = _fwd_mm(xc, kc, g, impl.fwd)
    # residuals: inputs in the compute dtype; the original dtypes travel as zero-size arrays
    return y.astype(cd), (xc, kc, jnp.zeros((0,), x.dtype), jnp.zeros((0,), k.dtype))


def _conv_bwd(stride, pads, cd, impl, res, gy):
    xc, kc, xd, kd = res
    g = _geometry(xc.shape, kc.shape, stride, pads)
    gy = gy.astype(cd)
    if impl.dx in ("xla", "xla_s2d") or impl.dw == "xla":
        _, vjp = jax.vjp(lambda a, b: _xla_conv(a, b, g, cd), xc, kc)
        xla_dx, xla_dw = vjp(gy.astype(jnp.float32))
    if impl.dx == "xla" or (impl.dx == "xla_s2d" and (g.s == 1 or max(g.kh, g.kw) <= g.s)):
        dx = xla_dx
    elif impl.dx == "xla_s2d":
        one = lambda z, k2: lax.conv_general_dilated(z, k2, (1, 1), "VALID", dimension_numbers=_DN,
                                                     preferred_element_type=jnp.float32)
        _, vjp = jax.vjp(lambda a: space_to_depth_conv(a, kc, g.s, g.pads, one), xc)
        dx = vjp(gy.astype(jnp.float32))[0]
    else:
        dx = _dx_mm(gy, kc, g, impl.dx, impl.wt_barrier)
    if impl.dw == "xla":
        dw = xla_dw
    elif impl.dw.startswith("xla_b"):
        dw = _dw_xla_split(xc, kc, gy, g, cd, int(impl.dw[5:]))
    else:
        dw = _dw_mm(xc, gy, g, impl.dw, impl.wt_barrier)
    return dx.astype(xd.dtype), dw.astype(kd.dtype)


_conv.defvjp(_conv_fwd, _conv_bwd)


def space_to_depth_conv(x, kernel, stride: int, pads, conv1):
    """A stride-s conv as ``conv1(z, k2)``, a VALID stride-1 conv of z = space_to_depth(padded x) with k2.

    With K = s * ceil(k / s) and the kernel zero-padded to K x K,
    ``y[o] = sum_t xp[s o + t] w[t] = sum_{p, a} z[o + p, a] w2[p, a]`` where t = s p + a,
    ``z[m, a] = xp[s m + a]`` and ``w2[p, a] = w[s p + a]``. Exact (same products, the extra
    taps multiply zeros); gradients flow through the reshapes by autodiff.
    """
    b, h, w, c = x.shape
    kh, kw, _, n = kernel.shape
    s = int(stride)
    (pt, pb), (pl, pr) = pads
    ho = (h + pt + pb - kh) // s + 1
    wo = (w + pl + pr - kw) // s + 1
    th, tw = -(-kh // s), -(-kw // s)                                # taps per axis after the rewrite
    hz, wz = ho + th - 1, wo + tw - 1
    xp = lax.pad(x, jnp.zeros((), x.dtype), ((0, 0, 0), (pt, s * hz - h - pt, 0), (pl, s * wz - w - pl, 0), (0, 0, 0)))
    z = xp.reshape(b, hz, s, wz, s, c).transpose(0, 1, 3, 2, 4, 5).reshape(b, hz, wz, s * s * c)
    kp = jnp.pad(kernel, ((0, s * th - kh), (0, s * tw - kw), (0, 0), (0, 0)))
    k2 = kp.reshape(th, s, tw, s, c, n).transpose(0, 2, 1, 3, 4, 5).reshape(th, tw, s * s * c, n)
    return conv1(z, k2)


def conv2d(x, kernel, stride: int = 1, padding: Padding = None, *, compute_dtype: Optional[Dtype] = None,
           impl: Optional[ConvImpl] = None):
    """Cross-correlation of x (B, H, W, Cin) with kernel (kh, kw, Cin, Cout), like
    ``lax.conv_general_dilated(x, kernel, (stride, stride), padding, dimension_numbers=('NHWC', 'HWIO', 'NHWC'))``.

    padding: None = torch's ``k // 2`` on every side; an int; 'SAME'/'VALID'; or ((top, bottom), (left, right)).
    compute_dtype: dtype of the dot operands (default: the promoted dtype of x and kernel);
      accumulation is always float32, the result has ``compute_dtype``; the gradients come
      back in the dtypes of x and kernel (float32 master weights stay float32).
    impl: a :class:`ConvImpl` (static); default :func:`default_impl` of the compute dtype.
    """
    if x.ndim != 4 or kernel.ndim != 4:
        raise ValueError(f"conv2d: x must be NHWC and kernel HWIO, got {x.shape} and {kernel.shape}")
    cd = jnp.dtype(compute_dtype) if compute_dtype is not None else jnp.result_type(x.dtype, kernel.dtype)
    pads = normalize_padding(padding, x.shape[1:3], kernel.shape[:2], stride)
    _geometry(x.shape, kernel.shape, stride, pads)                  # validate at trace time
    impl = default_impl(cd) if impl is None else impl
    if impl.s2d and int(stride) > 1:
        return space_to_depth_conv(x, kernel, stride, pads,
                                   lambda z, k2: _conv(z, k2, 1, ((0, 0), (0, 0)), cd, impl))
    return _conv(x, kernel, int(stride), pads, cd, impl)


def conv2d_reference(x, kernel, stride: int = 1, padding: Padding = None, *, compute_dtype=None):
    """The plain JAX formulation (lax.conv_general_dilated + autodiff) with the same dtype rules."""
    cd = jnp.dtype(compute_dtype) if compute_dtype is not None else jnp.result_type(x.dtype, kernel.dtype)
    pads = normalize_padding(padding, x.shape[1:3], kernel.shape[:2], stride)
    y = lax.conv_general_dilated(x.astype(cd), kernel.astype(cd), (stride, stride), pads, dimension_numbers=_DN,
                                 preferred_element_type=jnp.float32)
    return y.astype(cd)


# --------------------------------------------------------------------------- flax module

class Conv(nn.Module):
    """Drop-in for ``nn.Conv(features, (k, k), (s, s), padding=..., use_bias=...)`` with square kernels.

    Parameters: ``kernel`` (kh, kw, Cin, features) and, if ``use_bias``, ``bias`` (features,),
    both in ``param_dtype``; ``dtype`` is the compute dtype (None: promoted from the input).
    """
    features: int
    kernel_size: Sequence[int] = (3, 3)
    strides: Union[int, Sequence[int]] = 1
    padding: Padding = None
    use_bias: bool = True
    dtype: Optional[Dtype] = None
    param_dtype: Dtype = jnp.float32
    kernel_init: Callable = nn.initializers.lecun_normal()
    bias_init: Callable = nn.initializers.zeros
    impl: Optional[ConvImpl] = None

    @nn.compact
    def __call__(self, x):
        ks = tuple(self.kernel_size) if not isinstance(self.kernel_size, int) else (self.kernel_size,) * 2
        st = self.strides if isinstance(self.strides, int) else tuple(self.strides)
        if not isinstance(st, int):
            if len(set(st)) != 1:
                raise ValueError(f"Conv: only equal strides are supported, got {self.strides}")
            st = st[0]
        kernel = self.param("kernel", self.kernel_init, ks + (x.shape[-1], self.features), self.param_dtype)
        cd = self.dtype if self.dtype is not None else jnp.result_type(x.dtype, self.param_dtype)
        y = conv2d(x, kernel, st, self.padding, compute_dtype=cd, impl=self.impl)
        if self.use_bias:
            bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
            y = y + bias.astype(y.dtype)
        return y
