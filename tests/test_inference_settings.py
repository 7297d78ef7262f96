"""The inference-time settings of prjax.readout.inference_fn: model.prior_fill="linear" (the prior branch
gets the host's Delaunay interpolation), model.inference_max_side (large frames run at a smaller
size, the outputs resized back) and model.inference_scales / inference_flat_spread (the depths at several
sizes averaged, pulled towards linear interpolation on flat triangles), against independent computations."""
import cv2
import jax
import numpy as np
import pytest

from conftest import config_with
from prjax import model as model_lib
from prjax import readout
from prjax.baselines import linear_fill, triangle_spread
from prjax.config import validate_config
from prjax.errors import ConfigError

H, W = 32, 48


def _with(mc, **fields):
    mc = mc.copy_and_resolve_references()
    for k, v in fields.items():
        mc[k] = v
    return mc


def _part_of(tree, shapes):
    """The arrays of ``tree`` at the paths of ``shapes`` (a sub-network's variables), checked for shape."""
    if not isinstance(shapes, dict):
        assert np.shape(tree) == shapes.shape
        return tree
    return {k: _part_of(tree[k], v) for k, v in shapes.items()}


@pytest.fixture(scope="module")
def net():
    """A PR-Net with the push-pull prior and prior_skip, random weights, and one frame; and the fresh initial
    variables of the same network with ``model.prior_gate`` (one compiled init serves both: the ungated
    network's variables are a part of the gated one's)."""
    cfg = config_with("pretrain_indoor", {"data.height": H, "data.width": W})
    mc = cfg.model
    model = model_lib.build_model(mc)
    rng = np.random.default_rng(0)
    rgb = rng.random((1, H, W, 3)).astype(np.float32)
    sparse = np.where(rng.random((1, H, W, 1)) < 0.05, rng.uniform(1.0, 6.0, (1, H, W, 1)), 0).astype(np.float32)
    planes = model_lib.planes_for(sparse, mc)
    gated = model_lib.build_model(_with(mc, prior_gate=True))
    # compiled: un-jitted, flax's init runs the network op by op (one small compile per op and shape)
    fresh_gated = jax.device_get(
        jax.jit(lambda key: gated.init(key, rgb, sparse, planes, train=False))(jax.random.PRNGKey(0)))
    shapes = jax.eval_shape(lambda: model.init(jax.random.PRNGKey(0), rgb, sparse, planes, train=False))
    variables = _part_of(fresh_gated, shapes)
    # perturb the zero-initialised heads so that the network is not just its prior
    variables = jax.tree.map(lambda x: x + 0.01 * np.asarray(rng.standard_normal(np.shape(x)), np.float32)
                             if np.ndim(x) else x, variables)
    return mc, model, variables, rgb, sparse, (gated, fresh_gated)


_FORWARDS = {}


def _forward(model, mc, variables, rgb, sparse, prior_dense=None):
    """model_lib.forward, jit-compiled once per (network, with or without a given prior) in this module (the
    reference the inference settings are checked against)."""
    key = (id(model), prior_dense is None)
    if key not in _FORWARDS:
        _FORWARDS[key] = jax.jit(lambda v, r, s, d: model_lib.forward(model, mc, v, r, s, prior_dense=d))
    return _FORWARDS[key](variables, rgb, sparse, prior_dense)


def test_working_size():
    assert readout.working_size(480, 640, 0) == (480, 640)
    assert readout.working_size(228, 304, 320) == (228, 304)
    assert readout.working_size(480, 640, 320) == (240, 320)
    assert readout.working_size(480, 640, 256) == (192, 256)
    assert readout.working_size(352, 1216, 400) == (116, 400)


def test_resize_inputs_keeps_the_points_and_averages_the_rgb():
    rng = np.random.default_rng(1)
    rgb = rng.random((2, 40, 60, 3)).astype(np.float32)
    sparse = np.where(rng.random((2, 40, 60, 1)) < 0.2, rng.uniform(1, 5, (2, 40, 60, 1)), 0).astype(np.float32)
    small_rgb, small = readout.resize_inputs(rgb, sparse, (20, 30))
    np.testing.assert_allclose(small_rgb, rgb.reshape(2, 20, 2, 30, 2, 3).mean(axis=(2, 4)), atol=1e-6)
    for b in range(2):
        cells = {}
        for y, x in zip(*np.nonzero(sparse[b, ..., 0])):
            cells.setdefault((y // 2, x // 2), []).append(sparse[b, y, x, 0])
        expect = np.zeros((20, 30), np.float32)
        for (y, x), v in cells.items():
            expect[y, x] = np.mean(v)
        np.testing.assert_allclose(small[b, ..., 0], expect, rtol=1e-6)


def test_linear_prior_fill_equals_forward_with_the_linear_interpolation(net):
    mc, model, variables, rgb, sparse, _ = net
    got = readout.inference_fn(_with(mc, prior_fill="linear"))(variables, rgb, sparse)
    dense = linear_fill(sparse[0])[None]
    ref = _forward(model, mc, variables, rgb, sparse, prior_dense=dense)
    np.testing.assert_allclose(np.asarray(got["depth"]), np.asarray(ref["depth"]), rtol=1e-5, atol=1e-5)
    pushpull = readout.inference_fn(mc)(variables, rgb, sparse)
    assert np.abs(np.asarray(pushpull["depth"]) - np.asarray(got["depth"])).max() > 1e-3   # the fill matters


def test_max_side_runs_the_network_at_the_working_size(net):
    mc, model, variables, rgb, sparse, _ = net
    got = readout.inference_fn(_with(mc, inference_max_side=24))(variables, rgb, sparse)
    assert {k: np.shape(v) for k, v in got.items() if k != "planes"} == {
        "depth": (1, H, W, 1), "plane_index": (1, H, W, 1), "confidence": (1, H, W, 1)}
    small_rgb, small_sparse = readout.resize_inputs(rgb, sparse, (16, 24))
    ref = _forward(model, mc, variables, small_rgb, small_sparse)
    up = cv2.resize(np.asarray(ref["depth"])[0, ..., 0], (W, H), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(np.asarray(got["depth"])[0, ..., 0], up, rtol=1e-5, atol=1e-5)
    assert set(np.unique(got["plane_index"])) <= set(np.unique(np.asarray(ref["plane_index"])))


def test_training_refuses_the_inference_settings():
    """The working size is an inference-time setting; the linear prior fill trains (the data pipeline computes
    it, issue 21), but only for a model with a prior branch."""
    with pytest.raises(ConfigError, match="inference-time setting"):
        validate_config(config_with("pretrain_indoor", {"model.inference_max_side": 256}))
    for field, value in (("inference_scales", (0.75,)), ("inference_flat_spread", 0.2)):
        with pytest.raises(ConfigError, match=f"model.{field}=.*an inference-time setting"):
            validate_config(config_with("pretrain_indoor", {f"model.{field}": value}))
    validate_config(config_with("pretrain_indoor", {"model.prior_fill": "linear"}))
    with pytest.raises(ConfigError, match="needs model.prior='pyramid'"):
        validate_config(config_with("pretrain_indoor", {"model.prior_fill": "linear", "model.prior": "none",
                                                        "model.prior_skip": False}))


@pytest.mark.parametrize("max_side", [0, 24], ids=["frame size", "working size"])
def test_points_beyond_the_models_range_keep_their_measured_values(net, max_side):
    """Issue 22, item 3: all points at 20 m (one distinct depth: the UR planes fall back to 0.1-10 m) came out
    at <= 10.07 m. At the points the output is 20 m (also when the network runs at a working size), and
    everywhere else the read-out, inside the range."""
    from prjax import depth as depth_lib

    mc, model, variables, rgb, _, _ = net
    sparse = np.zeros((1, H, W, 1), np.float32)
    sparse[0, 3::7, 2::9] = 20.0
    got = readout.inference_fn(_with(mc, inference_max_side=max_side))(variables, rgb, sparse)
    d, at = np.asarray(got["depth"])[0, ..., 0], sparse[0, ..., 0] > 0
    _, hi = depth_lib.model_range(np.asarray(got["planes"]))
    assert (d[at] == 20.0).all()
    assert d[~at].max() <= float(np.asarray(hi)[0]) + 1e-4 < 11.0
    (rec,) = depth_lib.beyond_range(sparse, np.asarray(got["planes"]))
    assert rec["points"] == rec["of"] == int(at.sum()) and rec["share"] == 1.0


def test_prior_gate_starts_as_the_half_blend_of_the_loaded_network_and_its_prior(net):
    """model.prior_gate (a part config.init_from may add): a network without it, merged into a fresh gated
    one (checkpoint.merge_variables), gives pr_depth = the ungated network's depth and, with head_g at zero,
    depth = (prior + pr_depth) / 2; a part the network lacks is refused; an old config without the field
    counts as the default (model_differences)."""
    from prjax import checkpoint as ckpt_lib
    from prjax import prior as prior_lib
    from prjax.errors import CheckpointError

    mc, model, variables, rgb, sparse, (gated, fresh) = net
    planes = model_lib.planes_for(sparse, mc)
    merged = ckpt_lib.merge_variables(fresh, jax.device_get(variables))
    assert np.all(np.asarray(merged["params"]["head_g"]["kernel"]) == 0)
    got = jax.jit(lambda v: gated.apply(v, rgb, sparse, planes, train=False))(merged)
    ref = readout.inference_fn(mc)(variables, rgb, sparse)     # the points are in range: depth = forward's
    np.testing.assert_allclose(got["pr_depth"], ref["depth"], rtol=1e-5, atol=1e-5)
    prior = np.asarray(prior_lib.pyramid_fill(sparse)[0])
    np.testing.assert_allclose(got["depth"], 0.5 * (prior + np.asarray(ref["depth"])), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got["gate"], 0.5)
    with pytest.raises(CheckpointError, match="'head_g'"):
        ckpt_lib.merge_variables(jax.device_get(variables), jax.device_get(merged))
    old = {"model": {k: v for k, v in mc.to_dict().items() if k != "prior_gate"}}
    assert ckpt_lib.model_differences(old, {"model": mc.to_dict()}) == {}
    assert ckpt_lib.model_differences(old, {"model": _with(mc, prior_gate=True).to_dict()}) == {
        "model.prior_gate": (False, True)}


@pytest.mark.parametrize("override,message", [
    ("model.inferense_max_side=256", "unknown config field 'model.inferense_max_side' (in "
     "--config.model.inferense_max_side=256); did you mean model.inference_max_side? (of model.*, only model.dtype, "
     "model.prior_fill, model.inference_max_side, model.inference_scales, model.inference_flat_spread can be "
     "overridden: the checkpoint fixes the rest)"),
    ("model.num_plane=16", "did you mean model.num_planes or "),
    ("model.num_planes=16", "--config.model.num_planes: the model settings come from the checkpoint's saved config "
     "and cannot be overridden (of model.*, only model.dtype, model.prior_fill, model.inference_max_side, "
     "model.inference_scales, model.inference_flat_spread can)"),
])
def test_a_model_override_at_inference_names_what_can_be_overridden(override, message, tmp_path):
    """Issue 30: a typo in a model.* override of predict / evaluate gets a "did you mean" and the fields that can be
    overridden (checked before the checkpoint is read: the path need not exist)."""
    from prjax.checkpoint import load_for_inference

    with pytest.raises(ConfigError) as e:
        load_for_inference(tmp_path / "none", None, ["data.val_size=2", override])
    assert message in str(e.value) and "\n" not in str(e.value)


def test_triangle_spread_by_hand():
    """One triangle (2 m, 2 m, 3 m corners): (3 - 2) / 2 inside it, inf outside the hull; no triangle: inf."""
    d = np.zeros((10, 10), np.float32)
    d[0, 0], d[0, 9], d[9, 0] = 2.0, 2.0, 3.0
    s = triangle_spread(d)[..., 0]
    assert s.shape == (10, 10) and s.dtype == np.float32
    np.testing.assert_allclose(s[[0, 1, 2, 0, 4], [0, 1, 5, 9, 4]], 0.5)
    assert np.isinf(s[9, 9]) and np.isinf(s[6, 6])                 # beyond the hypotenuse
    d[3, 9] = 2.0             # Delaunay: the diagonal (0, 0)-(3, 9); (0, 0), (0, 9), (3, 9) is flat, the other not
    s = triangle_spread(d)[..., 0]
    assert s[1, 8] == 0.0 and s[1, 1] == pytest.approx(0.5) and np.isinf(s[9, 9])
    collinear = np.zeros((10, 10), np.float32)
    collinear[2, 1], collinear[2, 5], collinear[2, 8] = 1.0, 2.0, 3.0
    assert np.isinf(triangle_spread(collinear)).all() and np.isinf(triangle_spread(collinear[:, :6])).all()


def test_multiscale_depth_is_the_mean_of_the_sizes_then_the_flat_blend(net):
    """model.inference_scales: the mean of the depth at the frame's size and at each scale (resized back, as
    inference_max_side does); with model.inference_flat_spread s: linear + min(1, spread / s) (mean - linear)."""
    mc, model, variables, rgb, sparse, _ = net
    native = np.asarray(_forward(model, mc, variables, rgb, sparse)["depth"])[0, ..., 0]
    small_rgb, small_sparse = readout.resize_inputs(rgb, sparse, (16, 24))
    half = cv2.resize(np.asarray(_forward(model, mc, variables, small_rgb, small_sparse)["depth"])[0, ..., 0], (W, H),
                      interpolation=cv2.INTER_LINEAR)
    mean = (native + half) / 2
    got = readout.inference_fn(_with(mc, inference_scales=(0.5,)))(variables, rgb, sparse)
    np.testing.assert_allclose(np.asarray(got["depth"])[0, ..., 0], mean, rtol=1e-5, atol=1e-5)
    assert np.abs(mean - native).max() > 1e-3                      # the second size matters
    one = readout.inference_fn(readout.single_size(_with(mc, inference_scales=(0.5,), inference_flat_spread=0.3)))
    np.testing.assert_allclose(np.asarray(one(variables, rgb, sparse)["depth"])[0, ..., 0], native, rtol=1e-5, atol=1e-5)
    blend = readout.inference_fn(_with(mc, inference_scales=(0.5,), inference_flat_spread=0.3))(variables, rgb, sparse)
    lin, spread = linear_fill(sparse[0])[..., 0], triangle_spread(sparse[0])[..., 0]
    w = np.clip(spread / 0.3, 0, 1)
    assert 0 < w.min() < 1 and (w == 1).any()
    np.testing.assert_allclose(np.asarray(blend["depth"])[0, ..., 0], lin + w * (mean - lin), rtol=1e-5, atol=1e-5)
    assert {k: np.shape(v) for k, v in blend.items() if k != "planes"} == {
        "depth": (1, H, W, 1), "plane_index": (1, H, W, 1), "confidence": (1, H, W, 1)}


@pytest.mark.parametrize("fields,message", [
    (dict(inference_scales=(0.0,)), r"model.inference_scales=\(0.0,\): every factor must be finite and > 0"),
    (dict(inference_scales=(float("nan"),)), "every factor must be finite and > 0"),
    (dict(inference_flat_spread=-0.1), r"model.inference_flat_spread=-0.1: must be finite and >= 0"),
])
def test_bad_multiscale_settings_are_one_line(net, fields, message):
    mc = net[0]
    with pytest.raises(ConfigError, match=message):
        readout.inference_fn(_with(mc, **fields))


def test_spread_feature_by_hand():
    """model.gate_spread's input: spread / (spread + 0.2); one triangle of corners 2, 2, 3 m (spread 0.5):
    0.5 / 0.7 inside, 1 outside the hull; a flat triangle: 0; no point in a batch row: ones."""
    from prjax.baselines import spread_feature

    d = np.zeros((10, 10), np.float32)
    d[0, 0], d[0, 9], d[9, 0] = 2.0, 2.0, 3.0
    t = spread_feature(d)[..., 0]
    assert t.shape == (10, 10) and t.dtype == np.float32
    assert t[1, 1] == pytest.approx(0.5 / 0.7) and t[9, 9] == 1.0
    d[9, 0] = 2.0
    assert spread_feature(d)[1, 1, 0] == 0.0
    rows = readout.prior_spread_for(np.stack([d[..., None], np.zeros((10, 10, 1), np.float32)]))
    assert rows.shape == (2, 10, 10, 1) and rows[0, 1, 1, 0] == 0.0 and (rows[1] == 1).all()


def test_gate_spread_starts_as_the_gated_network_and_its_head_moves_the_gate(net):
    """model.gate_spread (a part config.init_from may add): the gated network's variables merged into a fresh
    one with the spread head give the gated network's outputs (head_gs starts at zero); head_gs's bias b moves
    the gate to sigmoid(b) where head_g is 0; inference_fn feeds it the spread at every size of the read-out;
    without the spread the network refuses to run, and a config without prior_gate or the linear prior is refused."""
    from prjax import checkpoint as ckpt_lib

    mc, model, variables, rgb, sparse, (gated, fresh_gated) = net
    mc_g = _with(mc, prior_gate=True, prior_fill="linear")
    mc_s = _with(mc_g, gate_spread=True)
    spread_net = model_lib.build_model(mc_s)
    planes = model_lib.planes_for(sparse, mc)
    lin, t = readout.prior_dense_for(sparse), readout.prior_spread_for(sparse)
    fresh = jax.device_get(jax.jit(lambda key: spread_net.init(key, rgb, sparse, planes, train=False, prior_dense=lin,
                                                               prior_spread=t))(jax.random.PRNGKey(1)))
    g_vars = ckpt_lib.merge_variables(fresh_gated, jax.device_get(variables))
    merged = ckpt_lib.merge_variables(fresh, g_vars)
    assert np.all(np.asarray(merged["params"]["head_gs"]["kernel"]) == 0)
    apply_s = jax.jit(lambda v, t: spread_net.apply(v, rgb, sparse, planes, train=False, prior_dense=lin, prior_spread=t))
    got = apply_s(merged, t)
    ref = jax.jit(lambda v: gated.apply(v, rgb, sparse, planes, train=False, prior_dense=lin))(g_vars)
    np.testing.assert_allclose(got["depth"], ref["depth"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got["gate"], 0.5)
    moved = jax.tree.map(lambda x: x, merged)
    moved["params"]["head_gs"]["bias"] = np.full_like(merged["params"]["head_gs"]["bias"], 1.0)
    np.testing.assert_allclose(apply_s(moved, t)["gate"], 1 / (1 + np.exp(-1.0)), rtol=1e-5)
    moved["params"]["head_gs"]["bias"] = merged["params"]["head_gs"]["bias"]
    moved["params"]["head_gs"]["kernel"] = np.full_like(merged["params"]["head_gs"]["kernel"], 0.01)
    a, b = np.asarray(apply_s(moved, t)["gate"]), np.asarray(apply_s(moved, np.zeros_like(t))["gate"])
    assert np.abs(a - b).max() > 1e-4                                  # the spread reaches the gate
    one = readout.inference_fn(mc_s)(merged, rgb, sparse)
    np.testing.assert_allclose(one["depth"], ref["depth"], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="model.gate_spread: the network needs prior_spread"):
        spread_net.apply(merged, rgb, sparse, planes, train=False, prior_dense=lin)
    for fields in (dict(prior_gate=False), dict(prior_fill="pushpull")):
        cfg = config_with("pretrain_indoor", {"data.height": H, "data.width": W})
        cfg.model = _with(mc_s, **fields)
        with pytest.raises(ConfigError, match="model.gate_spread=True feeds the gate"):
            validate_config(cfg)
