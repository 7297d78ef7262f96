"""ONNX export (prjax/export/, --format onnx): the export-only formulations compute the same values
(prjax/portable.py), the flattened graph is the same function, ONNX Runtime runs the exported file on the
shared real NYU and KITTI frames and agrees with prjax's own inference (the function predict uses), depth
stays > 0, a batch of 2 works, frames of another size are refused, and an op the converter lacks is named
in one line.

Tolerance of the round trip, in metres: at every pixel |depth_onnx - depth_prjax| <= ATOL_M + RTOL x
(d_D - d_1) = 1 mm + 2e-4 of the frame's plane range (3 mm indoors, 1.8 cm for KITTI's 2.7-86 m), and on
average <= MEAN_M = 0.1 mm. Why: the two runtimes compute the same float32 graph in different orders (ONNX
Runtime's NCHWc convolutions and fused batch norms, XLA's fusions), so the logits differ by float32
rounding, ~1e-5 of their size; the read-out sum_p d_p softmax(l)_p turns a logit difference dl into a depth
difference of up to dl x (d_D - d_1) / 4 where two far planes compete, so the difference scales with the
plane range. Measured: at most 1.7e-4 m on the NYU frames (range ~10 m) and 6.1e-3 m on KITTI (range ~83 m,
at a pixel at 50 m), on average below 1e-5 m. The bound stays below what the data can show: indoors
below the 1/256 m = 3.9 mm step of the 16-bit PNGs that store depths (and Kinect's ~1 cm noise at 1 m), on
KITTI below a LiDAR's ~2 cm accuracy. A wrong op (a shifted window, a lost padding, a wrong plane) moves
many pixels by centimetres to metres and fails both bounds.

The ONNX tests skip with their reason when onnx, onnxruntime or jax2onnx are not installed
(``pip install -c constraints.txt -e ".[onnx]" && pip install -c constraints.txt --no-deps jax2onnx``).
"""
import importlib.util
import pathlib

import cv2
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import TINY_H, TINY_W, call_main
from prjax import checkpoint as ckpt_lib
from prjax import export as export_lib
from prjax import guided_filter as gf_lib
from prjax import layers
from prjax import model as model_lib
from prjax import readout
from prjax import portable
from prjax import pr
from prjax.errors import DataError, ExportError
from prjax.tools import export as export_cli

ATOL_M = 1e-3            # metres, see the module docstring
RTOL = 2e-4
MEAN_M = 1e-4
ATOL_CONFIDENCE = 1e-3   # a probability: measured <= 2e-4; far below any --min_confidence threshold
SHIPPED = ckpt_lib.PRETRAINED_DIR / "indoor"

_MISSING = [m for m in ("onnx", "onnxruntime", "onnx_ir", "jax2onnx") if importlib.util.find_spec(m) is None]
needs_onnx = pytest.mark.skipif(bool(_MISSING), reason=f"ONNX export packages not installed ({', '.join(_MISSING)}): "
                                f"{export_lib.ONNX_INSTALL}")


# ============================================================================ export-only formulations
def _both(fn, *args):
    """fn(*args) in the usual form and in the export form (prjax.portable)."""
    normal = np.asarray(fn(*args))
    with portable.portable():
        port = np.asarray(fn(*args))
    return normal, port


@pytest.mark.parametrize("d", [2, 8, 64])
def test_encode_portable_equals_searchsorted(d):
    rng = np.random.default_rng(d)
    planes = np.sort(rng.uniform(0.5, 80.0, (3, d)), axis=1).astype(np.float32)
    planes[2] = np.linspace(1.0, 10.0, d, dtype=np.float32)
    depth = rng.uniform(0.0, 90.0, (3, 5, 70, 1)).astype(np.float32)
    mid = 0.5 * (planes[:, :-1] + planes[:, 1:])
    depth[:, 0, :d - 1, 0] = mid                      # exactly on a cell boundary
    depth[:, 1, :d, 0] = planes                       # exactly on a plane
    depth[:, 2, :3, 0] = (0.0, -1.0, 1000.0)          # invalid, negative, beyond the last plane
    for k in (0, 1):
        normal, port = _both(lambda a, b: pr.encode(a, b)[k], depth, planes)
        np.testing.assert_array_equal(normal, port)


@pytest.mark.parametrize("shape", [(2, 9, 11, 3), (1, 8, 8, 5), (1, 1, 1, 2), (1, 2, 3, 1)])
def test_max_pool_portable_equals_reduce_window(shape):
    x = jax.random.normal(jax.random.PRNGKey(sum(shape)), shape)
    normal, port = _both(layers.max_pool_3x3_s2, x)
    assert port.shape == normal.shape
    np.testing.assert_array_equal(normal, port)


@pytest.mark.parametrize("radius", [0, 1, 4, 7])
def test_box_filter_portable_equals_reduce_window(radius):
    x = jax.random.normal(jax.random.PRNGKey(radius), (2, 13, 17, 5)) * 10
    normal, port = _both(gf_lib.box_filter, x, radius)
    np.testing.assert_allclose(port, normal, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("ph,pw", [(3, 0), (0, 5), (4, 7)])
def test_edge_pad_portable_equals_jnp_pad(ph, pw):
    x = jax.random.normal(jax.random.PRNGKey(ph + pw), (2, 5, 6, 3))
    normal, port = _both(lambda a: model_lib._pad(a, ph, pw, "edge"), x)
    np.testing.assert_array_equal(normal, port)


def test_portable_switch_is_scoped_and_never_reuses_a_cached_trace():
    depth = np.full((1, 2, 2, 1), 3.0, np.float32)
    planes = np.linspace(1.0, 9.0, 8, dtype=np.float32)[None]
    pr.encode(depth, planes)                          # compiles and caches the usual form
    assert not portable.enabled()
    with portable.portable():
        assert portable.enabled()
        jaxpr = jax.make_jaxpr(lambda a: pr.encode(a, planes))(depth)
    assert not portable.enabled()
    names = export_lib._primitives(jaxpr.jaxpr)
    assert "lt_to" not in names and "scan" not in names, names
    assert "scan" in export_lib._primitives(jax.make_jaxpr(lambda a: pr.encode(a, planes))(depth).jaxpr)


def test_flat_jaxpr_is_the_same_function():
    """Calls inlined (jit, custom_jvp), weight-only equations folded, big broadcasts of weights kept as ops."""
    w = jax.random.normal(jax.random.PRNGKey(0), (4, 4))
    scale = jnp.arange(4.0) + 1.0

    def fn(x):
        y = jax.jit(lambda a: a @ (w * jax.nn.relu(scale)[None]))(x)       # a weight-only product: folded
        return jax.nn.softplus(y) + jnp.broadcast_to(jnp.sum(w), (x.shape[0], 256, 256)).mean(axis=(1, 2))[:, None]

    spec = jax.ShapeDtypeStruct((3, 4), jnp.float32)
    flat = export_lib._flat_jaxpr(fn, [spec])
    names = export_lib._primitives(flat.jaxpr)
    assert not {"jit", "pjit", "custom_jvp_call"} & set(names), names
    assert "broadcast_in_dim" in names                                      # (3, 256, 256) is not stored
    assert max(np.size(c) for c in flat.consts) <= export_lib.FOLD_MIN_ELEMENTS
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(1), (3, 4)))
    np.testing.assert_allclose(jax.core.eval_jaxpr(flat.jaxpr, flat.consts, x)[0], fn(x), rtol=1e-6)


def test_onnx_spec_of_the_shipped_settings():
    mc = config_with_model(prior="pyramid", prior_skip=True, prior_fill="linear", inference_max_side=256)
    s = export_lib.onnx_spec(mc, 480, 640)
    assert (s["height"], s["width"]) == (192, 256) and s["inputs"] == ["rgb", "sparse", "prior"]
    assert s["outputs"] == ["depth", "confidence"]
    assert export_lib.onnx_spec(mc, 228, 304)["height"] == 192                # the same graph for the crop
    assert (export_lib.onnx_spec(mc, 352, 1216)["height"], export_lib.onnx_spec(mc, 352, 1216)["width"]) == (76, 256)
    plain = export_lib.onnx_spec(config_with_model(), 228, 304)
    assert (plain["height"], plain["width"], plain["inputs"]) == (228, 304, ["rgb", "sparse"])
    assert export_lib.onnx_spec(config_with_model(name="regression"), 64, 64)["outputs"] == ["depth"]
    with pytest.raises(ValueError, match="must be positive"):
        export_lib.onnx_spec(mc, 0, 64)


def config_with_model(**fields):
    from prjax.config import base_config

    mc = base_config().model
    for k, v in fields.items():
        mc[k] = v
    return mc


def _frame(h=16, w=24, seed=0):
    rng = np.random.default_rng(seed)
    sparse = np.where(rng.random((1, h, w, 1)) < 0.1, rng.uniform(0.5, 5.0, (1, h, w, 1)), 0).astype(np.float32)
    return rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8), sparse


def test_onnx_inputs_reads_uint8_as_0_to_255_and_refuses_float_outside_0_1():
    meta = export_lib.onnx_spec(config_with_model(), 16, 24)
    rgb8, sparse = _frame()
    feeds = export_lib.onnx_inputs(meta, rgb8, sparse)
    np.testing.assert_allclose(feeds["rgb"], rgb8.astype(np.float32) / 255, rtol=1e-6)
    assert feeds["rgb"].dtype == np.float32 and feeds["rgb"].max() <= 1.0
    with pytest.raises(ValueError, match=r"^float rgb must lie in \[0, 1\], got values in \[0, 255\]: divide"):
        export_lib.onnx_inputs(meta, rgb8.astype(np.float32), sparse)
    with pytest.raises(ValueError, match="rgb must be uint8 .* got dtype int64"):
        export_lib.onnx_inputs(meta, rgb8.astype(np.int64), sparse)


@pytest.mark.parametrize("bad,message", [
    (lambda s: s * 1000, "sparse frame 0 looks like millimetres, not metres"),
    (lambda s: -s, "sparse frame 0 holds negative depths"),
    (lambda s: np.where(s > 0, np.nan, 0), "sparse frame 0 holds NaN or inf"),
    (lambda s: s * 0, "sparse frame 0 has no valid"),
])
def test_onnx_inputs_runs_predicts_unit_checks_on_sparse(bad, message):
    meta = export_lib.onnx_spec(config_with_model(), 16, 24)
    rgb8, sparse = _frame()
    with pytest.raises(DataError, match=message) as e:
        export_lib.onnx_inputs(meta, rgb8, bad(sparse).astype(np.float32))
    assert "\n" not in str(e.value)


def _docs_onnx_snippet() -> str:
    text = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "deploy.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    (snippet,) = [b for b in blocks if "onnx_outputs(" in b]
    return snippet


def test_the_docs_onnx_runtime_example_runs_as_written(monkeypatch):
    """The ONNX Runtime example of docs/deploy.md, with the shipped settings' metadata and a stand-in session (no export):
    the call pattern of onnx_inputs / onnx_outputs works and the outputs come back at the frame size."""
    import sys
    import types

    from prjax.config import base_config, config_to_dict

    cfg = base_config()
    for k, v in dict(prior="pyramid", prior_skip=True, prior_fill="linear", inference_max_side=256).items():
        cfg.model[k] = v
    meta = {**export_lib.onnx_spec(cfg.model, 480, 640), "batch": 1, "config": config_to_dict(cfg)}
    seen = {}

    class Session:
        def __init__(self, path, providers=None):
            seen["path"] = path

        def run(self, names, feeds):
            seen["feeds"] = {k: v.shape for k, v in feeds.items()}
            shape = feeds["rgb"].shape[:3] + (1,)
            return [np.full(shape, 3.0, np.float32), np.full(shape, 0.5, np.float32)][:len(names)]

    monkeypatch.setitem(sys.modules, "onnxruntime", types.SimpleNamespace(InferenceSession=Session))
    monkeypatch.setattr(export_lib, "read_onnx_metadata", lambda path: meta)
    env: dict = {}
    exec(compile(_docs_onnx_snippet(), "docs/deploy.md", "exec"), env)
    assert seen["feeds"] == {"rgb": (1, 192, 256, 3), "sparse": (1, 192, 256, 1), "prior": (1, 192, 256, 1)}
    assert env["depth"].shape == env["confidence"].shape == (1, 480, 640, 1)


def test_onnx_outputs_needs_the_sparse_input_and_keeps_measured_points():
    """A point at 20 m, beyond the range of UA planes over 0.5-10 m: the output there is the measured 20 m, every
    other pixel (in-range points included) the graph's read-out."""
    from prjax.config import base_config, config_to_dict

    full = base_config()
    full.model.plane_setup, full.model.min_depth, full.model.max_depth = "UA", 0.5, 10.0
    meta = {**export_lib.onnx_spec(full.model, 16, 24), "config": config_to_dict(full)}
    _, sparse = _frame()
    sparse[0, 3, 4, 0] = 20.0
    graph = [np.full((1, 16, 24, 1), 9.9, np.float32), np.full((1, 16, 24, 1), 0.5, np.float32)]
    out = export_lib.onnx_outputs(meta, graph, sparse)
    assert out["depth"][0, 3, 4, 0] == 20.0
    assert (np.delete(out["depth"].ravel(), 3 * 24 + 4) == np.float32(9.9)).all()
    with pytest.raises(TypeError, match=r"takes the frames' sparse input .* not a frame size"):
        export_lib.onnx_outputs(meta, graph, (16, 24))


# ============================================================================ converter errors
@needs_onnx
def test_an_unsupported_primitive_is_named():
    """jnp.searchsorted's loop compares with lax.lt_to, which jax2onnx has no conversion for."""
    jaxpr = jax.make_jaxpr(lambda a, v: jnp.searchsorted(a, v, side="right"))(jnp.arange(8.0), jnp.ones(5))
    with pytest.raises(ExportError, match=r"no conversion for the JAX primitive 'lt_to'$"):
        export_lib.check_onnx_support(jaxpr.jaxpr)


@needs_onnx
@pytest.mark.slow(reason="the export command in its own Python process")
def test_cli_reports_an_unsupported_op_in_one_line(tiny_workdir, tmp_path, capsys, monkeypatch):
    from jax2onnx.plugins.plugin_system import PLUGIN_REGISTRY, import_all_plugins

    import_all_plugins()
    monkeypatch.delitem(PLUGIN_REGISTRY, "conv_general_dilated")
    out = tmp_path / "m.onnx"
    code, _, err = call_main(export_cli.main, ["--checkpoint", tiny_workdir, "--format", "onnx", "--out", out,
                                               "--height", TINY_H, "--width", TINY_W], capsys)
    assert code == 2 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("error: cannot export to ONNX") and "'conv_general_dilated'" in err


def test_missing_onnx_packages_are_one_clear_error(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_jax2onnx(name, *a, **k):
        if name == "jax2onnx":
            raise ImportError("No module named 'jax2onnx'", name="jax2onnx")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_jax2onnx)
    with pytest.raises(ExportError, match=r"jax2onnx is not installed\): pip install"):
        export_lib._onnx_packages()


# ============================================================================ round trips
@needs_onnx
@pytest.mark.slow(reason="converts a whole network to ONNX")
def test_cli_onnx_round_trip_batch_of_two(tiny_workdir, tmp_path, capsys):
    """prjax-export --format onnx on the tiny checkpoint (no host-side settings): a batch of 2 in ONNX Runtime
    equals prjax's inference frame by frame; other sizes and batches are refused with clear errors."""
    path = tmp_path / "tiny.onnx"
    code, stdout, err = call_main(export_cli.main, ["--checkpoint", tiny_workdir, "--format", "onnx", "--out", path,
                                                    "--height", TINY_H, "--width", TINY_W, "--batch", 2], capsys)
    assert code == 0, err
    assert "batch 2" in stdout and f"{TINY_H}x{TINY_W}" in stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.onnx"]
    m = export_lib.OnnxModel(path, threads=1)
    assert m.metadata["format"] == "prjax-onnx" and m.metadata["inputs"] == ["rgb", "sparse"]
    assert [(i.name, i.shape) for i in m.session.get_inputs()] == [("rgb", [2, TINY_H, TINY_W, 3]),
                                                                    ("sparse", [2, TINY_H, TINY_W, 1])]
    assert [o.name for o in m.session.get_outputs()] == ["depth", "confidence"]
    rng = np.random.default_rng(0)
    rgb = rng.random((2, TINY_H, TINY_W, 3), dtype=np.float32)
    gt = rng.uniform(0.5, 9.0, (2, TINY_H, TINY_W, 1)).astype(np.float32)
    sparse = np.where(rng.random((2, TINY_H, TINY_W, 1)) < 0.02, gt, 0).astype(np.float32)
    got = m(rgb, sparse)
    ck = ckpt_lib.load_checkpoint(tiny_workdir)
    fn = readout.inference_fn(ck.config.model)
    _compare(got, [fn(ck.variables, rgb[i:i + 1], sparse[i:i + 1]) for i in range(2)])
    with pytest.raises(ValueError, match="export again with --height 32 --width 32"):
        m(rgb[:, :32, :32], sparse[:, :32, :32])
    one = m(rgb[1], sparse[1])                          # the helper runs any batch (chunks, padded)
    np.testing.assert_array_equal(one["depth"], got["depth"][1:2])
    with pytest.raises(Exception, match="(?s)invalid dimensions.*Expected: 2"):   # the graph itself: ONNX Runtime
        m.run({"rgb": rgb[:1], "sparse": sparse[:1]})


def _compare(got: dict, refs: list[dict]):
    depth = np.concatenate([np.asarray(r["depth"]) for r in refs])
    conf = np.concatenate([np.asarray(r["confidence"]) for r in refs])
    assert got["depth"].shape == depth.shape and got["confidence"].shape == conf.shape
    assert (got["depth"] > 0).all() and np.isfinite(got["depth"]).all()      # the depth > 0 guarantee
    planes = np.concatenate([np.asarray(r["planes"]) for r in refs])
    bound = ATOL_M + RTOL * (planes[:, -1] - planes[:, 0])[:, None, None, None]
    err = np.abs(got["depth"] - depth)
    worst = np.unravel_index(np.argmax(err / bound), err.shape)
    print(f"ONNX vs prjax: max |depth difference| {err.max():.2e} m, mean {err.mean():.2e} m; worst against the "
          f"bound {err[worst]:.2e} m of {bound[worst[0], 0, 0, 0]:.2e} m at {depth[worst]:.2f} m "
          f"(depths {depth.min():.2f}-{depth.max():.2f} m); confidence {np.abs(got['confidence'] - conf).max():.2e}")
    assert (err <= bound).all() and err.mean() <= MEAN_M
    assert np.abs(got["confidence"] - conf).max() <= ATOL_CONFIDENCE


@pytest.fixture(scope="module")
def shipped():
    if not (SHIPPED / "config.json").is_file():
        pytest.skip(f"no shipped model at {SHIPPED}")
    return ckpt_lib.load_checkpoint(SHIPPED)


def _nyu(realdata, num=500):
    """The four real NYU frames (480 x 640) with ``num`` uniform points of their raw depth (seeded)."""
    frames = []
    for i, f in enumerate(sorted((realdata / "nyu" / "val" / "official").glob("*.h5"))):
        with h5py.File(f, "r") as h:
            rgb = np.transpose(h["rgb"][()], (1, 2, 0)).astype(np.float32) / 255.0
            depth = h["depth"][()].astype(np.float32)
        rng = np.random.default_rng(1000 + i)
        idx = rng.choice(np.flatnonzero(depth > 0), num, replace=False)
        sparse = np.zeros_like(depth)
        sparse.flat[idx] = depth.flat[idx]
        frames.append((rgb, sparse[..., None]))
    if not frames:
        pytest.skip(f"no NYU frames under {realdata / 'nyu'}")
    return frames


@needs_onnx
@pytest.mark.slow(reason="the shipped model converted to ONNX, on full-size frames")
def test_shipped_model_on_the_real_nyu_frames(shipped, realdata, tmp_path):
    """pretrained/indoor with its saved inference settings (the linear prior and the 256-px working size run
    on the host, in onnx_inputs / onnx_outputs): one export for 480 x 640 frames, batch 2, runs at 192 x 256;
    the 304 x 228 centre crops have the same working size and run through the same file."""
    proto, meta = export_lib.export_onnx(shipped, 480, 640, batch=2)
    assert (meta["height"], meta["width"], meta["batch"]) == (192, 256, 2)
    assert meta["inputs"] == ["rgb", "sparse", "prior"] and meta["prior_fill"] == "linear"
    path = export_lib.save_onnx(tmp_path / "indoor.onnx", proto)
    m = export_lib.OnnxModel(path)
    fn = readout.inference_fn(shipped.config.model)
    frames = _nyu(realdata)
    for crop in (None, (228, 304)):
        for k in range(0, len(frames) - 1, 2):
            pair = frames[k:k + 2]
            if crop:
                top, left = (480 - crop[0]) // 2, (640 - crop[1]) // 2
                pair = [(r[top:top + crop[0], left:left + crop[1]], s[top:top + crop[0], left:left + crop[1]])
                        for r, s in pair]
            rgb, sparse = np.stack([r for r, _ in pair]), np.stack([s for _, s in pair])
            got = m(rgb, sparse)
            _compare(got, [fn(shipped.variables, rgb[i:i + 1], sparse[i:i + 1]) for i in range(2)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["indoor.onnx"]


@needs_onnx
@pytest.mark.slow(reason="the shipped model converted to ONNX, on full-size frames")
def test_shipped_model_on_the_real_kitti_frames(shipped, realdata, tmp_path):
    """The same model on the three KITTI val_selection_cropped frames (1216 x 352; their velodyne_raw is
    simulated from the ground truth, realdata/MANIFEST.md; an indoor model, so this checks the export, not
    accuracy): working size 76 x 256, which the network pads to 96 x 256 (the export's edge padding)."""
    base = realdata / "kitti" / "depth_selection" / "val_selection_cropped"
    files = sorted((base / "velodyne_raw").glob("*.png"))
    if not files:
        pytest.skip(f"no velodyne_raw PNGs under {base}")
    proto, meta = export_lib.export_onnx(shipped, 352, 1216)
    assert (meta["height"], meta["width"], meta["batch"]) == (76, 256, 1)
    m = export_lib.OnnxModel(export_lib.save_onnx(tmp_path / "indoor_kitti.onnx", proto))
    fn = readout.inference_fn(shipped.config.model)
    for f in files:
        image = base / "image" / f.name.replace("velodyne_raw", "image")
        rgb = cv2.cvtColor(cv2.imread(str(image), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(np.float32)[None] / 255
        sparse = (cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0)[None, ..., None]
        _compare(m(rgb, sparse), [fn(shipped.variables, rgb, sparse)])
