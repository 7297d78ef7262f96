"""prjax/model.py: PRNet / RegressionNet shapes, modes, gradients, padding, parameter count.

Compile budget (2 shared CPU cores): the full network is compiled three times in the
default tests: init (64x96), one train+eval step (64x96, also called on a second batch
to check there is no retrace) and an eval forward at the odd size 50x70. Everything
else uses jax.eval_shape. Full-size and bfloat16 runs are marked slow.
"""
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from prjax import config as config_lib
from prjax import model as model_lib
from prjax import pr
from prjax.losses import pr_loss

PAPER_PARAMS = 14.34e6
PARAMS_D8 = 14_624_649          # same layer sizes as ../shared/bench/torch_prnet.py
PER_PLANE = 8 * 9 + (64 * 9 + 1) + (32 * 9 + 1)   # plane_in conv, head_p, guide_conv2 per extra plane


def make_batch(key, b, h, w, d, density=0.02):
    k = jax.random.split(key, 4)
    rgb = jax.random.uniform(k[0], (b, h, w, 3))
    gt = jax.random.uniform(k[1], (b, h, w, 1), minval=0.5, maxval=9.5)
    sparse = jnp.where(jax.random.uniform(k[2], (b, h, w, 1)) < density, gt, 0.0)
    planes = pr.make_planes(sparse, d)
    return rgb, sparse, planes, gt


def n_params(tree):
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(tree)))


def abstract_init(net, b, h, w, d):
    args = (jax.ShapeDtypeStruct((b, h, w, 3), jnp.float32), jax.ShapeDtypeStruct((b, h, w, 1), jnp.float32),
            jax.ShapeDtypeStruct((b, d), jnp.float32))
    variables = jax.eval_shape(lambda *a: net.init(jax.random.PRNGKey(0), *a, train=False), *args)
    out = jax.eval_shape(lambda v, *a: net.apply(v, *a, train=False), variables, *args)
    return variables, out


# ----------------------------------------------------------------------------- cheap (no compile)

def test_param_count_d8_within_2_percent_of_paper():
    variables, _ = abstract_init(model_lib.PRNet(8), 1, 64, 64, 8)
    n = n_params(variables["params"])
    assert n == PARAMS_D8
    assert abs(n / PAPER_PARAMS - 1) < 0.02, n


def test_param_count_and_shapes_d64():
    variables, out = abstract_init(model_lib.PRNet(64), 2, 64, 96, 64)
    assert n_params(variables["params"]) == PARAMS_D8 + 56 * PER_PLANE
    assert out["logits"].shape == out["refined_logits"].shape == out["probabilities"].shape == (2, 64, 96, 64)
    assert out["depth"].shape == out["residual"].shape == out["confidence"].shape == (2, 64, 96, 1)


@pytest.mark.parametrize("hw", [(64, 96), (50, 70), (228, 304), (352, 1216), (33, 31)])
def test_output_keys_shapes_dtypes_any_size(hw):
    h, w = hw
    _, out = abstract_init(model_lib.PRNet(8), 2, h, w, 8)
    assert set(out) == set(model_lib.OUTPUT_KEYS)
    for k in model_lib.OUTPUT_KEYS:
        c = 8 if k in ("logits", "refined_logits", "probabilities") else 1
        assert out[k].shape == (2, h, w, c), k
        assert out[k].dtype == (jnp.int32 if k == "plane_index" else jnp.float32), k


def test_bfloat16_params_stay_float32_outputs_float32():
    variables, out = abstract_init(model_lib.PRNet(8, dtype=jnp.bfloat16), 1, 64, 64, 8)
    assert {x.dtype for x in jax.tree.leaves(variables)} == {jnp.dtype(jnp.float32)}
    assert out["depth"].dtype == out["probabilities"].dtype == jnp.float32


def test_without_guided_filter_fewer_params():
    variables, out = abstract_init(model_lib.PRNet(8, use_guided_filter=False), 1, 64, 64, 8)
    assert "guide_conv1" not in variables["params"]
    assert n_params(variables["params"]) == PARAMS_D8 - (3 * 32 * 9 + 64 + 32 * 8 * 9 + 8)
    assert out["refined_logits"].shape == (1, 64, 64, 8)


def test_regression_net_shapes():
    net = model_lib.RegressionNet()
    variables, out = abstract_init(net, 2, 50, 70, 8)
    assert set(out) == {"depth"} and out["depth"].shape == (2, 50, 70, 1)
    assert "plane_in" not in variables["params"] and "decoder" in variables["params"]


def test_build_model_reads_config():
    c = config_lib.base_config()
    m = model_lib.build_model(c.model)
    assert isinstance(m, model_lib.PRNet) and m.num_planes == 8 and m.use_guided_filter
    assert m.gf_radius == c.model.gf_radius and m.gf_eps == c.model.gf_eps and m.dtype == jnp.float32
    mc = ml_collections.ConfigDict(c.model.to_dict())
    mc.update(num_planes=64, guided_filter=False, dtype="bfloat16")
    m = model_lib.build_model(mc)
    assert m.num_planes == 64 and not m.use_guided_filter and m.dtype == jnp.bfloat16
    mc.name = "regression"
    assert isinstance(model_lib.build_model(mc), model_lib.RegressionNet)
    mc.name = "unet"
    with pytest.raises(ValueError):
        model_lib.build_model(mc)
    mc.name, mc.dtype = "prnet", "float64"
    with pytest.raises(ValueError):
        model_lib.build_model(mc)


def test_build_model_conv_impl_same_parameters():
    """config.model.conv_impl reaches the encoder; both choices have the same parameter tree.

    Equality of values and gradients is tested on the encoder (where every switched conv is):
    tests/test_layers.py::test_encoder_conv_impl_fast_equals_xla_value_and_gradient.
    """
    c = config_lib.base_config()
    assert c.model.conv_impl in ("xla", "fast")
    trees = {}
    for ci in ("xla", "fast"):
        mc = ml_collections.ConfigDict(c.model.to_dict())
        mc.conv_impl = ci
        m = model_lib.build_model(mc)
        assert m.conv_impl == ci
        trees[ci] = jax.tree.map(lambda x: (x.shape, x.dtype), abstract_init(m, 1, 64, 64, 8)[0])
        mc.name = "regression"
        assert model_lib.build_model(mc).conv_impl == ci
    assert trees["xla"] == trees["fast"]
    mc = ml_collections.ConfigDict(c.model.to_dict())
    del mc["conv_impl"]                                   # configs saved before the field existed
    assert model_lib.build_model(mc).conv_impl == model_lib.DEFAULT_CONV_IMPL
    mc.conv_impl = "winograd"
    with pytest.raises(ValueError, match="conv_impl"):
        model_lib.build_model(mc)


def test_shape_errors():
    net = model_lib.PRNet(8)
    with pytest.raises(ValueError, match="num_planes"):
        abstract_init(net, 1, 32, 32, 4)
    with pytest.raises(ValueError, match="sparse"):
        jax.eval_shape(lambda: net.init(jax.random.PRNGKey(0), jnp.zeros((1, 32, 32, 3)),
                                        jnp.zeros((1, 32, 30, 1)), jnp.ones((1, 8)), train=False))


def test_padding_is_zero_for_sparse_and_edge_for_rgb():
    rgb, sparse, planes, _ = make_batch(jax.random.PRNGKey(1), 2, 50, 70, 8, density=0.3)
    rgb_p, mask_p, res_p = jax.device_get(jax.jit(model_lib.prepare_inputs)(rgb, sparse, planes))
    rgb, sparse = np.asarray(rgb), np.asarray(sparse)
    assert rgb_p.shape == (2, 64, 96, 3) and mask_p.shape == (2, 64, 96, 8) and res_p.shape == (2, 64, 96, 1)
    mask, res = pr.sparse_to_inputs(sparse, planes)
    np.testing.assert_array_equal(mask_p[:, :50, :70], mask)
    np.testing.assert_array_equal(res_p[:, :50, :70], res)
    assert np.abs(mask_p[:, 50:]).max() == 0 and np.abs(mask_p[:, :, 70:]).max() == 0
    assert np.abs(res_p[:, 50:]).max() == 0 and np.abs(res_p[:, :, 70:]).max() == 0
    assert mask_p[:, :50, :70].sum() == (sparse > 0).sum() > 0      # one plane per measurement
    np.testing.assert_array_equal(rgb_p[:, 63, :70], rgb[:, 49])       # edge replication
    np.testing.assert_array_equal(rgb_p[:, :50, 95], rgb[:, :, 69])


# ----------------------------------------------------------------------------- compiled (3 compiles)

H, W, B, D = 64, 96, 2, 8


@pytest.fixture(scope="module")
def net():
    return model_lib.PRNet(D)


@pytest.fixture(scope="module")
def variables(net):
    rgb, sparse, planes, _ = make_batch(jax.random.PRNGKey(0), B, H, W, D)
    return jax.jit(lambda k: net.init(k, rgb, sparse, planes, train=False))(jax.random.PRNGKey(42))


@pytest.fixture(scope="module")
def step(net, variables):
    """One jit-compiled function: train forward + loss + grad, and the eval forward on the same batch."""
    traces = []

    @jax.jit
    def fn(variables, rgb, sparse, planes, gt):
        traces.append(1)

        def loss_fn(params):
            out, upd = net.apply({"params": params, "batch_stats": variables["batch_stats"]}, rgb, sparse,
                                 planes, train=True, mutable=["batch_stats"])
            loss, _ = pr_loss(out, gt, planes, num_planes=D)
            return loss, (out, upd["batch_stats"])

        (loss, (out_train, new_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(variables["params"])
        out_eval = net.apply(variables, rgb, sparse, planes, train=False)
        return loss, grads, new_stats, out_train, out_eval

    results = [fn(variables, *make_batch(jax.random.PRNGKey(s), B, H, W, D)) for s in (10, 11)]
    return results, traces


@pytest.fixture(scope="module")
def odd_eval(net, variables):
    """Eval forward at a size not divisible by 32 (params do not depend on the input size)."""
    rgb, sparse, planes, _ = make_batch(jax.random.PRNGKey(3), 1, 50, 70, D)
    return jax.jit(lambda v, *a: net.apply(v, *a, train=False))(variables, rgb, sparse, planes)


def _check_outputs(out, b, h, w, d):
    assert set(out) == set(model_lib.OUTPUT_KEYS)
    out = jax.device_get(out)
    for k in model_lib.OUTPUT_KEYS:
        c = d if k in ("logits", "refined_logits", "probabilities") else 1
        assert out[k].shape == (b, h, w, c), k
        assert np.all(np.isfinite(out[k])), k
    assert np.abs(out["residual"]).max() <= 0.5
    np.testing.assert_allclose(out["probabilities"].sum(-1), 1.0, atol=1e-5)
    assert out["plane_index"].min() >= 0 and out["plane_index"].max() < d


def test_variables_float32_and_count(variables):
    assert n_params(variables["params"]) == PARAMS_D8
    assert set(variables) == {"params", "batch_stats"}
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(variables))


def test_train_and_eval_outputs_shapes_finite(step):
    (loss, _, _, out_train, out_eval), _ = step[0]
    assert bool(jnp.isfinite(loss))
    _check_outputs(out_train, B, H, W, D)
    _check_outputs(out_eval, B, H, W, D)


def test_train_and_eval_mode_differ(step):
    (_, _, _, out_train, out_eval), _ = step[0]
    assert float(jnp.abs(out_train["logits"] - out_eval["logits"]).max()) > 1e-4
    assert float(jnp.abs(out_train["depth"] - out_eval["depth"]).max()) > 1e-4


def test_train_mode_updates_batch_stats(step, variables):
    (_, _, new_stats, _, _), _ = step[0]
    old, new = jax.tree.leaves(variables["batch_stats"]), jax.tree.leaves(new_stats)
    assert len(old) == len(new) > 0
    changed = [not np.allclose(a, b) for a, b in zip(old, new)]
    assert all(changed), f"{changed.count(False)} batch_stats leaves not updated"


def test_gradient_reaches_every_parameter(step):
    (_, grads, _, _, _), _ = step[0]
    flat = jax.tree_util.tree_flatten_with_path(jax.device_get(grads))[0]
    dead = [jax.tree_util.keystr(p) for p, g in flat if not np.any(g != 0)]
    nonfinite = [jax.tree_util.keystr(p) for p, g in flat if not np.all(np.isfinite(g))]
    assert not dead, dead
    assert not nonfinite, nonfinite


def test_no_retrace_for_second_batch(step):
    results, traces = step
    assert len(results) == 2 and len(traces) == 1
    assert float(jnp.abs(results[0][0] - results[1][0])) > 0      # different batches, different loss


def test_odd_size_eval(odd_eval):
    _check_outputs(odd_eval, 1, 50, 70, D)


def test_guided_filter_changes_logits(step):
    (_, _, _, _, out_eval), _ = step[0]
    assert float(jnp.abs(out_eval["refined_logits"] - out_eval["logits"]).max()) > 1e-6


# ----------------------------------------------------------------------------- slow (one compile each)

@pytest.mark.slow(reason="the full network at NYU's full size")
@pytest.mark.parametrize("b,h,w,d", [(1, 228, 304, 8), (1, 352, 1216, 64)], ids=["nyu", "kitti"])
def test_full_size_eval(b, h, w, d):
    net = model_lib.PRNet(d)
    rgb, sparse, planes, _ = make_batch(jax.random.PRNGKey(5), b, h, w, d, density=0.01)

    @jax.jit
    def run(key, rgb, sparse, planes):
        v = net.init(key, rgb, sparse, planes, train=False)
        return net.apply(v, rgb, sparse, planes, train=False)

    _check_outputs(run(jax.random.PRNGKey(0), rgb, sparse, planes), b, h, w, d)


@pytest.mark.slow(reason="compiles the network twice more (bfloat16, regression)")
def test_bfloat16_train_step_and_regression_net_run():
    rgb, sparse, planes, gt = make_batch(jax.random.PRNGKey(6), 2, 50, 70, D)
    net = model_lib.PRNet(D, dtype=jnp.bfloat16)
    reg = model_lib.RegressionNet(dtype=jnp.bfloat16)

    @jax.jit
    def run(key):
        v = net.init(key, rgb, sparse, planes, train=False)

        def loss_fn(params):
            out, _ = net.apply({"params": params, "batch_stats": v["batch_stats"]}, rgb, sparse, planes,
                               train=True, mutable=["batch_stats"])
            return pr_loss(out, gt, planes, num_planes=D)[0], out
        (loss, out), g = jax.value_and_grad(loss_fn, has_aux=True)(v["params"])
        rv = reg.init(key, rgb, sparse, planes, train=False)
        rout, _ = reg.apply(rv, rgb, sparse, planes, train=True, mutable=["batch_stats"])
        return loss, out, g, rout

    loss, out, g, rout = run(jax.random.PRNGKey(0))
    assert bool(jnp.isfinite(loss))
    _check_outputs(out, 2, 50, 70, D)
    assert all(x.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    assert rout["depth"].shape == (2, 50, 70, 1) and bool(jnp.all(rout["depth"] >= 0))
