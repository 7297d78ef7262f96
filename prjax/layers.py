"""Building blocks of the PR-Net encoder/decoders (Flax Linen, NHWC).

The one non-standard piece is :class:`Deconv`, a 3x3 stride-2 transposed
convolution computed as four sub-pixel ("phase") convolutions followed by a
depth-to-space interleave. It is numerically the same function as

    nn.ConvTranspose(features, (3, 3), strides=(2, 2), padding=((1, 2), (1, 2)))

with the same (3, 3, Cin, Cout) kernel (flax's un-flipped ``transpose_kernel=False``
convention), which in turn is torch's
``ConvTranspose2d(Cin, Cout, 3, stride=2, padding=1, output_padding=1)`` with the
torch weight ``w_t[ci, co, i, j] == kernel[2 - i, 2 - j, ci, co]``: the output is
exactly (2H, 2W). Why: on XLA-CPU the backward pass of a dilated-input
convolution (what ``ConvTranspose`` lowers to) is many times slower than four
small dense convolutions that skip the zeros of the dilated input.

Derivation (one axis, flax convention): ``y[o] = sum_k xd[o + k - 1] w[k]`` with
``xd`` the 2x-dilated input, ``xd[2i] = x[i]``, zero elsewhere and past the end.
For ``o = 2m`` only ``k = 1`` hits a sample: ``y[2m] = w[1] x[m]``; for
``o = 2m + 1``: ``y[2m+1] = w[0] x[m] + w[2] x[m+1]`` (``x[H] = 0``). In 2-D the
four output phases (row parity, column parity) are plain VALID correlations of
the bottom/right zero-padded input with the sub-kernels
``w[1,1]`` (1x1), ``w[1, ::2]`` (1x2), ``w[::2, 1]`` (2x1), ``w[::2, ::2]`` (2x2).
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp
from jax import lax

from prjax import conv as conv_lib
from prjax import portable

Dtype = Any

# config.model.conv_impl: how the strided convolutions (stem 7x7/2, the 3x3/2 first convs of
# layers 2-4 and their 1x1/2 projections) are computed. Both give the same function (same
# parameters, same values; gradients equal to float32 rounding, tests/test_layers.py):
#   "xla"  flax's nn.Conv (lax.conv_general_dilated and its autodiff transpose);
#   "fast" prjax.conv.Conv with its default formulation: XLA forward and weight gradient, the
#          input gradient through the stride-1 space-to-depth rewrite (no dilated-input conv).
CONV_IMPLS = ("xla", "fast")


def check_conv_impl(conv_impl: str) -> str:
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"model.conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    return conv_impl


def strided_conv(features: int, kernel_size: int, stride: int, padding, dtype, conv_impl: str, name: str):
    """A bias-free conv module: nn.Conv, or prjax.conv.Conv when ``conv_impl == "fast"`` and stride > 1.

    Same parameter tree ({"kernel": (k, k, Cin, features)}) either way.
    """
    check_conv_impl(conv_impl)
    if conv_impl == "fast" and stride > 1:
        return conv_lib.Conv(features, (kernel_size,) * 2, stride, padding=padding, use_bias=False, dtype=dtype,
                             param_dtype=jnp.float32, kernel_init=conv_init, name=name)
    return nn.Conv(features, (kernel_size,) * 2, (stride,) * 2, padding=padding, use_bias=False, dtype=dtype,
                   param_dtype=jnp.float32, kernel_init=conv_init, name=name)

# torch BatchNorm2d(momentum=0.1) keeps 0.9 of the old running statistics.
BN_MOMENTUM = 0.9
BN_EPSILON = 1e-5

# He-normal (fan_out, untruncated: jax's "normal"), as torchvision's ResNet
# (kaiming_normal_, mode="fan_out") and the usual choice for ReLU nets; used for
# every conv, deconv and head (torch's own default is a fan-in uniform).
conv_init = nn.initializers.variance_scaling(2.0, "fan_out", "normal")


def _corr(x, w):
    """VALID stride-1 correlation, NHWC x HWIO."""
    return lax.conv_general_dilated(x, w, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))


def depth_to_space_phases(ee, eo, oe, oo):
    """Interleave four (B,H,W,C) phase maps into (B,2H,2W,C).

    ``out[:, 2m + a, 2n + b] = phase[a][b][:, m, n]`` with a, b = row, column parity
    (e = even = 0, o = odd = 1).
    """
    b, h, w, c = ee.shape
    top = jnp.stack([ee, eo], axis=3).reshape(b, h, 2 * w, c)     # even rows
    bot = jnp.stack([oe, oo], axis=3).reshape(b, h, 2 * w, c)     # odd rows
    return jnp.stack([top, bot], axis=2).reshape(b, 2 * h, 2 * w, c)


def phase_deconv(x, kernel):
    """3x3 stride-2 transposed conv of x (B,H,W,Cin) with kernel (3,3,Cin,Cout) -> (B,2H,2W,Cout).

    Same values as ``lax.conv_transpose(x, kernel, (2, 2), ((1, 2), (1, 2)))``.
    """
    if x.ndim != 4 or kernel.shape[:2] != (3, 3) or kernel.shape[2] != x.shape[-1]:
        raise ValueError(f"phase_deconv: x {x.shape} (B,H,W,Cin) and kernel {kernel.shape} (3,3,Cin,Cout) expected")
    h, w = x.shape[1:3]
    xp = jnp.pad(x, ((0, 0), (0, 1), (0, 1), (0, 0)))               # x[H] = x[W] = 0
    ee = _corr(x, kernel[1:2, 1:2])                                   # (H, W)
    eo = _corr(xp[:, :h], kernel[1:2, 0::2])                          # rows even, cols odd
    oe = _corr(xp[:, :, :w], kernel[0::2, 1:2])                       # rows odd, cols even
    oo = _corr(xp, kernel[0::2, 0::2])
    return depth_to_space_phases(ee, eo, oe, oo)


class Deconv(nn.Module):
    """3x3 stride-2 transposed convolution, output exactly (2H, 2W) (torch padding=1, output_padding=1).

    Parameter ``kernel`` has the shape (3, 3, Cin, Cout) of ``nn.ConvTranspose``'s
    and the same meaning (see module docstring), so the two are interchangeable.
    """
    features: int
    use_bias: bool = False
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    kernel_init: Callable = conv_init
    bias_init: Callable = nn.initializers.zeros

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", self.kernel_init, (3, 3, x.shape[-1], self.features), self.param_dtype)
        bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype) if self.use_bias else None
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        y = phase_deconv(x, kernel)
        if bias is not None:
            y = y + bias
        return y


def batch_norm(train: bool, dtype: Dtype, name: str | None = None, scale_init=nn.initializers.ones):
    return nn.BatchNorm(use_running_average=not train, momentum=BN_MOMENTUM, epsilon=BN_EPSILON,
                        dtype=dtype, param_dtype=jnp.float32, scale_init=scale_init, name=name)


class ConvBNReLU(nn.Module):
    """Conv (no bias, 'SAME'-style symmetric padding k//2 as torch) + BatchNorm + optional ReLU."""
    features: int
    kernel_size: int = 3
    stride: int = 1
    relu: bool = True
    dtype: Dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x, train: bool):
        p = self.kernel_size // 2
        x = strided_conv(self.features, self.kernel_size, self.stride, ((p, p), (p, p)), self.dtype,
                         self.conv_impl, "conv")(x)
        x = batch_norm(train, self.dtype, name="bn")(x)
        return nn.relu(x) if self.relu else x


class DeconvBNReLU(nn.Module):
    """Decoder block: Deconv (3x3, stride 2, no bias) + BatchNorm + ReLU."""
    features: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x, train: bool):
        x = Deconv(self.features, dtype=self.dtype, name="deconv")(x)
        x = batch_norm(train, self.dtype, name="bn")(x)
        return nn.relu(x)


class BasicBlock(nn.Module):
    """ResNet BasicBlock (He et al. 2016), projection shortcut (1x1 conv + BN) when shape changes."""
    features: int
    stride: int = 1
    dtype: Dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x, train: bool):
        y = ConvBNReLU(self.features, 3, self.stride, dtype=self.dtype, conv_impl=self.conv_impl,
                       name="conv1")(x, train)
        y = ConvBNReLU(self.features, 3, 1, relu=False, dtype=self.dtype, name="conv2")(y, train)
        if self.stride != 1 or x.shape[-1] != self.features:
            x = strided_conv(self.features, 1, self.stride, ((0, 0), (0, 0)), self.dtype, self.conv_impl,
                             "down_conv")(x)
            x = batch_norm(train, self.dtype, name="down_bn")(x)
        return nn.relu(y + x)


def max_pool_3x3_s2(x):
    """torch MaxPool2d(3, 2, padding=1): -inf padding, output ceil(H/2)."""
    if portable.enabled():
        return _max_pool_3x3_s2_slices(x)
    return nn.max_pool(x, (3, 3), (2, 2), padding=((1, 1), (1, 1)))


def _max_pool_3x3_s2_slices(x):
    """:func:`max_pool_3x3_s2` as the maximum of the 9 strided slices of the -inf-padded input (the export
    form, prjax/portable.py: ONNX Runtime's MaxPool does not take the 4-axis window of a reduce_window)."""
    h, w = x.shape[1:3]
    ho, wo = (h + 1) // 2, (w + 1) // 2
    xp = jnp.pad(x, ((0, 0), (1, 2 * ho - h), (1, 2 * wo - w), (0, 0)), constant_values=-jnp.inf)
    out = None
    for i in range(3):
        for j in range(3):
            t = xp[:, i:i + 2 * ho - 1:2, j:j + 2 * wo - 1:2]
            out = t if out is None else jnp.maximum(out, t)
    return out


class ResNet18Encoder(nn.Module):
    """Stem (7x7/2 conv + BN + ReLU), 3x3/2 max-pool, four stages of two BasicBlocks (64-128-256-512).

    Returns the features at 1/2 (stem), 1/4, 1/8, 1/16, 1/32 of the input size.
    """
    stage_sizes: Sequence[int] = (2, 2, 2, 2)
    widths: Sequence[int] = (64, 128, 256, 512)
    stem_features: int = 64
    dtype: Dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x, train: bool):
        x0 = ConvBNReLU(self.stem_features, 7, 2, dtype=self.dtype, conv_impl=self.conv_impl,
                        name="stem")(x, train)
        feats = [x0]
        x = max_pool_3x3_s2(x0)
        for i, (n, w) in enumerate(zip(self.stage_sizes, self.widths)):
            for j in range(n):
                stride = 2 if (i > 0 and j == 0) else 1
                x = BasicBlock(w, stride, dtype=self.dtype, conv_impl=self.conv_impl,
                               name=f"layer{i + 1}_{j}")(x, train)
            feats.append(x)
        return feats
