"""prjax/layers.py: the phase-split deconvolution and the ResNet-18 blocks."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prjax import layers

TORCH_PADDING = ((1, 2), (1, 2))     # flax ConvTranspose padding == torch ConvTranspose2d(3, 2, 1, output_padding=1)


def _torch_deconv_reference(x, w_t):
    """numpy ConvTranspose2d(k=3, stride=2, padding=1, output_padding=1), torch weight layout (Cin,Cout,3,3).

    Scatter definition: out[2i - 1 + ki, 2j - 1 + kj] += x[i, j] w_t[:, :, ki, kj], output (2H, 2W).
    """
    b, h, w, _ = x.shape
    cout = w_t.shape[1]
    out = np.zeros((b, 2 * h + 2, 2 * w + 2, cout), np.float64)       # one extra row/col each side
    for ki in range(3):
        for kj in range(3):
            contrib = np.einsum("bhwi,io->bhwo", x, w_t[:, :, ki, kj])
            out[:, ki:ki + 2 * h:2, kj:kj + 2 * w:2] += contrib        # index 2i - 1 + k, shifted by +1
    return out[:, 1:2 * h + 1, 1:2 * w + 1]


@pytest.mark.parametrize("shape", [(2, 5, 7, 3), (1, 1, 1, 2), (1, 4, 4, 8)])
def test_phase_deconv_matches_conv_transpose_and_torch(shape):
    cout = 4
    kx, kk = jax.random.split(jax.random.PRNGKey(sum(shape)))
    x = jax.random.normal(kx, shape)
    kernel = jax.random.normal(kk, (3, 3, shape[-1], cout))
    params = {"params": {"kernel": kernel}}
    ref = nn.ConvTranspose(cout, (3, 3), strides=(2, 2), padding=TORCH_PADDING, use_bias=False).apply(params, x)
    got = layers.Deconv(cout).apply(params, x)
    assert got.shape == (shape[0], 2 * shape[1], 2 * shape[2], cout)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    # the same function as torch's, with the kernel flipped and (Cin, Cout) first
    w_t = np.transpose(np.asarray(kernel)[::-1, ::-1], (2, 3, 0, 1))
    np.testing.assert_allclose(got, _torch_deconv_reference(np.asarray(x, np.float64), w_t), rtol=1e-4, atol=1e-4)


def test_flax_same_padding_is_not_torch():
    # documents why the padding is explicit: 'SAME' pads (2, 1), torch's semantics need (1, 2)
    x = jax.random.normal(jax.random.PRNGKey(0), (1, 4, 4, 2))
    kernel = jax.random.normal(jax.random.PRNGKey(1), (3, 3, 2, 3))
    p = {"params": {"kernel": kernel}}
    same = nn.ConvTranspose(3, (3, 3), strides=(2, 2), padding="SAME", use_bias=False).apply(p, x)
    got = layers.Deconv(3).apply(p, x)
    assert same.shape == got.shape
    assert float(jnp.abs(same - got).max()) > 1e-2


def test_phase_deconv_gradients_match():
    x = jax.random.normal(jax.random.PRNGKey(2), (2, 6, 5, 3))
    kernel = jax.random.normal(jax.random.PRNGKey(3), (3, 3, 3, 4))
    cot = jax.random.normal(jax.random.PRNGKey(4), (2, 12, 10, 4))   # random cotangent

    def f_ref(x, k):
        return jnp.sum(jax.lax.conv_transpose(x, k, (2, 2), TORCH_PADDING,
                                              dimension_numbers=("NHWC", "HWIO", "NHWC")) * cot)

    def f_new(x, k):
        return jnp.sum(layers.phase_deconv(x, k) * cot)

    gx_ref, gk_ref = jax.grad(f_ref, argnums=(0, 1))(x, kernel)
    gx, gk = jax.grad(f_new, argnums=(0, 1))(x, kernel)
    np.testing.assert_allclose(gx, gx_ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(gk, gk_ref, rtol=1e-4, atol=1e-4)


def test_deconv_param_shape_bias_and_bf16():
    x = jnp.ones((1, 3, 3, 5))
    m = layers.Deconv(7, use_bias=True, dtype=jnp.bfloat16)
    v = m.init(jax.random.PRNGKey(0), x)
    assert v["params"]["kernel"].shape == (3, 3, 5, 7) and v["params"]["kernel"].dtype == jnp.float32
    assert v["params"]["bias"].shape == (7,)
    y = m.apply(v, x)
    assert y.shape == (1, 6, 6, 7) and y.dtype == jnp.bfloat16


def test_phase_deconv_rejects_bad_shapes():
    with pytest.raises(ValueError):
        layers.phase_deconv(jnp.ones((1, 4, 4, 3)), jnp.ones((3, 3, 2, 4)))
    with pytest.raises(ValueError):
        layers.phase_deconv(jnp.ones((1, 4, 4, 3)), jnp.ones((2, 2, 3, 4)))


def test_depth_to_space_layout():
    ph = [jnp.full((1, 2, 3, 1), v, jnp.float32) for v in range(4)]     # ee, eo, oe, oo
    y = np.asarray(layers.depth_to_space_phases(*ph))[0, :, :, 0]
    assert y.shape == (4, 6)
    np.testing.assert_array_equal(y[0::2, 0::2], 0)
    np.testing.assert_array_equal(y[0::2, 1::2], 1)
    np.testing.assert_array_equal(y[1::2, 0::2], 2)
    np.testing.assert_array_equal(y[1::2, 1::2], 3)


def test_resnet18_encoder_shapes_and_params():
    enc = layers.ResNet18Encoder()
    x = jnp.zeros((1, 64, 96, 64))
    variables = jax.eval_shape(lambda: enc.init(jax.random.PRNGKey(0), x, train=False))
    feats = jax.eval_shape(lambda v: enc.apply(v, x, train=False), variables)
    assert [f.shape for f in feats] == [(1, 32, 48, 64), (1, 16, 24, 64), (1, 8, 12, 128),
                                        (1, 4, 6, 256), (1, 2, 3, 512)]
    n = sum(int(np.prod(p.shape)) for p in jax.tree.leaves(variables["params"]))
    # torchvision resnet18 without fc (513000) and with a 64-channel stem (64*64*49 instead of 3*64*49)
    assert n == 11689512 - 513000 - 3 * 64 * 49 + 64 * 64 * 49


def test_basic_block_train_updates_stats_and_bn_settings():
    blk = layers.BasicBlock(8, stride=2)
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 8, 8, 4)) * 3 + 1
    v = blk.init(jax.random.PRNGKey(1), x, train=False)
    assert "down_conv" in v["params"]
    y, upd = blk.apply(v, x, train=True, mutable=["batch_stats"])
    assert y.shape == (2, 4, 4, 8) and bool(jnp.all(y >= 0))
    mean0 = v["batch_stats"]["conv1"]["bn"]["mean"]
    mean1 = upd["batch_stats"]["conv1"]["bn"]["mean"]
    assert not np.allclose(mean0, mean1)
    # momentum 0.9: new = 0.9 * old(=0) + 0.1 * batch mean
    conv_out = nn.Conv(8, (3, 3), (2, 2), padding=((1, 1), (1, 1)), use_bias=False).apply(
        {"params": v["params"]["conv1"]["conv"]}, x)
    np.testing.assert_allclose(mean1, 0.1 * conv_out.mean((0, 1, 2)), rtol=1e-4, atol=1e-5)
    bn = layers.batch_norm(True, jnp.float32)
    assert bn.momentum == 0.9 and bn.epsilon == 1e-5


def test_max_pool_matches_torch_semantics():
    x = jnp.arange(25, dtype=jnp.float32).reshape(1, 5, 5, 1) - 30.0   # all negative: -inf padding matters
    y = layers.max_pool_3x3_s2(x)
    assert y.shape == (1, 3, 3, 1)
    xn = np.asarray(x)[0, :, :, 0]
    exp = np.array([[xn[max(0, 2 * i - 1):2 * i + 2, max(0, 2 * j - 1):2 * j + 2].max() for j in range(3)]
                    for i in range(3)])
    np.testing.assert_array_equal(np.asarray(y)[0, :, :, 0], exp)


def _rel_close(a, b, rtol, name):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = max(np.abs(b).max(), 1e-30)
    err = np.abs(a - b).max() / scale
    print(f"{name}: max rel diff {err:.2e}")
    assert err <= rtol, (name, err)


@pytest.mark.slow(reason="compiles the encoder forward and backward twice (tests/test_conv.py checks every conv "
                         "formulation in the fast tier)")
def test_encoder_conv_impl_fast_equals_xla_value_and_gradient():
    """config.model.conv_impl only changes how the strided convs are computed, not what.

    Every conv the switch touches lives in the encoder (stem 7x7/2, layer2-4 3x3/2 conv1, their
    1x1/2 down_conv), so the check runs on the whole encoder in training mode (BatchNorm on batch
    statistics) rather than on the full PR-Net: the same coverage for a fraction of the compile
    time, with one BasicBlock per stage (the second block of each stage has no strided conv).
    Same parameter tree; features, batch statistics, and the gradients with respect to every
    parameter and to the input equal to float32 rounding (1e-5 relative to each leaf's scale).
    """
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 64, 64, 64))
    encs = {ci: layers.ResNet18Encoder(stage_sizes=(1, 1, 1, 1), conv_impl=ci) for ci in layers.CONV_IMPLS}
    v = jax.jit(lambda key: encs["xla"].init(key, x, train=False))(jax.random.PRNGKey(1))   # one compile
    v_fast = jax.eval_shape(lambda: encs["fast"].init(jax.random.PRNGKey(1), x, train=False))
    assert jax.tree.map(jnp.shape, v) == jax.tree.map(jnp.shape, v_fast)
    feats = jax.eval_shape(lambda: encs["xla"].apply(v, x, train=False))
    ws = [jax.random.normal(jax.random.PRNGKey(10 + i), f.shape) for i, f in enumerate(feats)]

    def run(enc):
        def loss(params, x):
            fs, upd = enc.apply({"params": params, "batch_stats": v["batch_stats"]}, x, train=True,
                                mutable=["batch_stats"])
            return sum(jnp.sum(f * w) for f, w in zip(fs, ws)), upd["batch_stats"]
        return jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))(v["params"], x)

    (l_x, st_x), (gp_x, gx_x) = run(encs["xla"])
    (l_f, st_f), (gp_f, gx_f) = run(encs["fast"])
    _rel_close(l_f, l_x, 1e-5, "loss")
    _rel_close(gx_f, gx_x, 1e-5, "d input")
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(gp_f), jax.tree.leaves(gp_x)):
        _rel_close(a, b, 1e-5, jax.tree_util.keystr(path))
    for a, b in zip(jax.tree.leaves(st_f), jax.tree.leaves(st_x)):
        _rel_close(a, b, 1e-5, "batch_stats")
    # the switch really swapped the strided convs (and only those)
    from prjax import conv as conv_lib
    assert isinstance(layers.strided_conv(8, 3, 2, ((1, 1), (1, 1)), jnp.float32, "fast", "c"), conv_lib.Conv)
    assert isinstance(layers.strided_conv(8, 3, 1, ((1, 1), (1, 1)), jnp.float32, "fast", "c"), nn.Conv)
    assert isinstance(layers.strided_conv(8, 7, 2, ((3, 3), (3, 3)), jnp.float32, "xla", "c"), nn.Conv)
    with pytest.raises(ValueError, match="conv_impl"):
        layers.check_conv_impl("winograd")
