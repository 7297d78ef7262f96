"""prjax.conv: the shifted-matmul formulations equal lax.conv_general_dilated in value and gradient."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prjax import conv as C

# (kernel, stride, H, W, Cin, Cout, padding)   padding None = torch k // 2
# 1x1, 3x3, 7x7 at stride 1 and 2 (the network's convs), odd sizes, and two explicit paddings.
CASES = [
    (1, 1, 5, 7, 3, 4, None),
    (1, 2, 7, 9, 3, 4, None),        # 1x1 stride 2 (ResNet projection), odd sizes
    (3, 1, 6, 5, 3, 4, None),
    (3, 2, 7, 8, 4, 5, None),        # odd height, stride 2 (layer 2-4 conv1)
    (7, 1, 9, 8, 2, 3, None),
    (7, 2, 11, 13, 3, 4, None),      # ResNet stem, odd sizes
    (2, 1, 5, 6, 3, 2, "VALID"),     # the decoder's phase sub-kernels
    (3, 2, 9, 7, 3, 2, "SAME"),      # asymmetric padding
]

IMPLS = [
    C.ConvImpl("tap", "tap", "dg_tap"),
    C.ConvImpl("row", "row", "t_row"),
    C.ConvImpl("all", "all", "t_all"),
    C.ConvImpl("xla", "xla_s2d", "xla_b4"),
    C.ConvImpl("xla", "xla", "dg_row", s2d=True),
    C.ConvImpl("row", "tap", "dg_all"),
    C.ConvImpl("xla", "xla", "t_tap", wt_barrier=False),
]


def _impls_for(i):
    """One rotating formulation per case (each formulation meets at least one case) plus the default
    (what config.model.conv_impl = "fast" uses) on every case."""
    out = [IMPLS[i % len(IMPLS)]]
    return out + [d for d in dict.fromkeys(C.DEFAULT_IMPL.values()) if d not in out]


def _data(k, s, h, w, cin, cout, pad, seed=0):
    ks = jax.random.split(jax.random.PRNGKey(seed), 3)
    x = jax.random.normal(ks[0], (2, h, w, cin), jnp.float32)
    kern = jax.random.normal(ks[1], (k, k, cin, cout), jnp.float32)
    y = C.conv2d_reference(x, kern, s, pad)
    gy = jax.random.normal(ks[2], y.shape, jnp.float32)
    return x, kern, gy


def _value_and_grads(f, x, kern, gy):
    """(f(x, kern), d/dx, d/dkern) for the cotangent gy, compiled as one function (op by op, every small
    primitive is compiled on its own, which costs more than the whole)."""
    def vg(x, kern, gy):
        y, vjp = jax.vjp(f, x, kern)
        return (y,) + tuple(vjp(gy.astype(y.dtype)))
    return jax.jit(vg)(x, kern, gy)


@pytest.mark.parametrize("i", range(len(CASES)), ids=lambda i: "k{}s{}_{}x{}_{}".format(*CASES[i][:4], CASES[i][6]))
def test_fp32_equals_lax_conv(i):
    k, s, h, w, cin, cout, pad = case = CASES[i]
    x, kern, gy = _data(*case)
    ref = _value_and_grads(lambda a, b: C.conv2d_reference(a, b, s, pad), x, kern, gy)
    for impl in _impls_for(i):
        got = _value_and_grads(lambda a, b: C.conv2d(a, b, s, pad, impl=impl), x, kern, gy)
        for name, g, r in zip(("y", "dx", "dw"), got, ref):
            assert g.shape == r.shape and g.dtype == r.dtype, (impl, name)
            np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-5, atol=1e-4,
                                       err_msg=f"{name} {impl}")


@pytest.mark.parametrize("case", [CASES[3], CASES[5]], ids=lambda c: f"k{c[0]}s{c[1]}_{c[2]}x{c[3]}")
def test_bf16_close_to_fp32(case):
    """bf16 operands, fp32 accumulation: close to the fp32 result; grads come back in the input dtypes."""
    k, s, h, w, cin, cout, pad = case
    x, kern, gy = _data(*case, seed=1)
    ref = _value_and_grads(lambda a, b: C.conv2d_reference(a, b, s, pad), x, kern, gy)
    ref_bf = _value_and_grads(lambda a, b: C.conv2d_reference(a, b, s, pad, compute_dtype=jnp.bfloat16), x, kern, gy)
    for impl in (C.ConvImpl("row", "row", "t_row"), C.DEFAULT_IMPL["bfloat16"]):
        got = _value_and_grads(lambda a, b: C.conv2d(a, b, s, pad, compute_dtype=jnp.bfloat16, impl=impl),
                               x, kern, gy)
        assert got[0].dtype == jnp.bfloat16 and got[1].dtype == jnp.float32 and got[2].dtype == jnp.float32
        for name, g, r, rb in zip(("y", "dx", "dw"), got, ref, ref_bf):
            g, r, rb = (np.asarray(v, np.float32) for v in (g, r, rb))
            scale = np.abs(r).max()
            # bf16 has an 8-bit mantissa: ~0.4 % relative per rounding; sums of K terms stay within ~1-2 %
            assert np.abs(g - r).max() <= 0.03 * scale, (name, impl, np.abs(g - r).max(), scale)
            assert np.abs(g - rb).max() <= 0.03 * scale, (name, impl)


def test_padding_and_shape_errors():
    x = jnp.zeros((1, 8, 8, 3))
    with pytest.raises(ValueError, match="Cin"):
        C.conv2d(x, jnp.zeros((3, 3, 4, 2)))
    with pytest.raises(ValueError, match="NHWC"):
        C.conv2d(x[0], jnp.zeros((3, 3, 3, 2)))
    with pytest.raises(ValueError, match="padding"):
        C.conv2d(x, jnp.zeros((3, 3, 3, 2)), padding="FULL")
    with pytest.raises(ValueError):
        C.ConvImpl(fwd="winograd")
    assert C.normalize_padding(None, (8, 8), (7, 7), 2) == ((3, 3), (3, 3))
    assert C.normalize_padding(1, (8, 8), (3, 3), 1) == ((1, 1), (1, 1))


def test_conv_module_matches_nn_conv():
    """Same parameter tree and values as nn.Conv with torch-style padding (and bias)."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 9, 11, 5))
    for k, s, bias in ((3, 1, True), (7, 2, False)):
        p = k // 2
        ref = nn.Conv(6, (k, k), (s, s), padding=((p, p), (p, p)), use_bias=bias)
        mine = C.Conv(6, (k, k), s, use_bias=bias, impl=C.ConvImpl("row", "row", "t_row"))
        v = ref.init(jax.random.PRNGKey(1), x)
        v2 = mine.init(jax.random.PRNGKey(1), x)
        assert jax.tree.map(jnp.shape, v) == jax.tree.map(jnp.shape, v2)
        if bias:
            v = jax.tree.map(lambda a: a + 0.1, v)          # non-zero bias
        np.testing.assert_allclose(np.asarray(jax.jit(mine.apply)(v, x)), np.asarray(jax.jit(ref.apply)(v, x)),
                                   rtol=1e-5, atol=1e-5)
        g_ref = jax.jit(jax.grad(lambda v: jnp.sum(ref.apply(v, x) ** 2)))(v)
        g_mine = jax.jit(jax.grad(lambda v: jnp.sum(mine.apply(v, x) ** 2)))(v)
        for a, b in zip(jax.tree.leaves(g_mine), jax.tree.leaves(g_ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-3)


def test_conv_module_bf16_dtypes():
    x = jax.random.normal(jax.random.PRNGKey(0), (1, 8, 8, 4))
    m = C.Conv(3, (3, 3), dtype=jnp.bfloat16)
    v = m.init(jax.random.PRNGKey(1), x)
    assert v["params"]["kernel"].dtype == jnp.float32
    y = m.apply(v, x)
    assert y.dtype == jnp.bfloat16
    g = jax.grad(lambda v: jnp.sum(m.apply(v, x).astype(jnp.float32)))(v)
    assert g["params"]["kernel"].dtype == jnp.float32 and g["params"]["bias"].dtype == jnp.float32


def test_split_weight_gradient_uses_chunks_on_large_maps():
    """xla_b4 on a map big enough to be split (batch 4, 32x32 rows >= SPLIT_MIN_ROWS per chunk) is still exact."""
    x, kern, gy = _data(3, 1, 32, 32, 2, 3, None)
    x = jnp.concatenate([x, x[::-1] * 0.5])
    gy = jnp.concatenate([gy, gy * 2.0])
    ref = jax.vjp(lambda b: C.conv2d_reference(x, b), kern)[1](gy)[0]
    got = jax.vjp(lambda b: C.conv2d(x, b, impl=C.ConvImpl("xla", "xla", "xla_b4")), kern)[1](gy)[0]
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-5, atol=1e-3)


def test_second_order_not_needed_but_jvp_fails_cleanly():
    """custom_vjp functions support reverse mode (what training uses); forward mode raises, not silently wrong."""
    x = jnp.ones((1, 4, 4, 2))
    k = jnp.ones((3, 3, 2, 2))
    with pytest.raises(TypeError):
        jax.jvp(lambda a: C.conv2d(a, k, impl=C.ConvImpl("row", "row", "t_row")), (x,), (x,))
