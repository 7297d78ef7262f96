"""Serialise the inference function with ``jax.export`` (StableHLO), loadable without prjax's model code.

    python -m prjax.export --checkpoint runs/nyu --out prnet_nyu.jaxexport --height 228 --width 304
    python -m prjax.export --checkpoint runs/kitti --out prnet_kitti.jaxexport --height 352 --width 1216 \\
        --platforms cpu,cuda

What is exported: ``f(weights, rgb, sparse) -> {"depth", "plane_index", "confidence", "planes"}``
(regression networks: ``{"depth"}``), the eval-mode forward pass of
:func:`prjax.model.forward`, with the planes computed inside from the sparse input
(``pr.make_planes``, the config's setup and depth range), and the read-out of
:func:`prjax.model.inference_outputs` (as predict: the measured value at a sparse point beyond
the model's range, :mod:`prjax.depth`).

* Shapes: ``rgb`` float32 ``(b, H, W, 3)`` in [0, 1], ``sparse`` float32 ``(b, H, W, 1)`` in
  metres (0 = none). The batch ``b`` is symbolic (``jax.export.symbolic_shape``): any batch
  size works with one file. **H and W are fixed per export** (``--height`` / ``--width``);
  export once per frame size. Outputs are (b, H, W, 1) (``planes`` (b, D)); depth in metres.
* Weights: **passed as an argument**, not baked into the StableHLO (which stays small and
  compiles like the jit-compiled function); they are stored next to it in the same file,
  as a flat list of arrays in the order of the exported argument ``weights``.
* Platforms: the current JAX backend by default; ``--platforms cpu,cuda`` lowers for several.

File format (a zip archive, members stored uncompressed)::

    metadata.json   {"format": "prjax-jaxexport", "version": 1, "config": {...}, "model": ...,
                     "num_planes", "plane_setup", "min_depth", "max_depth", "height", "width",
                     "inputs": {...shapes...}, "outputs": [...], "platforms": [...], "step", ...}
    exported.bin    jax.export.Exported.serialize()
    weights.npz     w00000, w00001, ... (numpy arrays)

Loading needs only jax, numpy and the standard library::

    import io, json, zipfile, numpy as np, jax
    with zipfile.ZipFile("model.jaxexport") as z:
        meta = json.loads(z.read("metadata.json"))
        exp = jax.export.deserialize(bytearray(z.read("exported.bin")))
        npz = np.load(io.BytesIO(z.read("weights.npz")))
        weights = [npz[f"w{i:05d}"] for i in range(len(npz.files))]
    out = exp.call(weights, rgb, sparse)        # dict: depth (b, H, W, 1), ...

:func:`load_exported` does exactly that. The command line is :mod:`prjax.tools.export`.

``--out`` (:func:`check_out_file`, checked before the network is loaded): an earlier prjax export there
is replaced; any other file only with ``--overwrite``; a folder, or a path under a regular file, is refused.

**ONNX** (``--format onnx``, :func:`export_onnx`): the same eval-mode network as one ONNX graph (opset 23)
with the weights inside, for ONNX Runtime / TensorRT, through the converter jax2onnx (optional packages,
:data:`ONNX_INSTALL`). How: the network is traced with the export-only formulations of
:mod:`prjax.portable`, every call inlined and every equation on weights alone computed at export time
(:func:`_flat_jaxpr`); :func:`check_onnx_support` names any primitive the converter lacks; jax2onnx
converts the flat jaxpr with its primitive plugins only. Inputs ``rgb`` (B, h, w, 3) in [0, 1], ``sparse``
(B, h, w, 1) metres and, with ``model.prior_fill="linear"``, ``prior`` (B, h, w, 1) metres; outputs
``depth`` (B, h, w, 1) metres and (PR-Net) ``confidence``. B, h and w are **fixed** (``--batch``, the frame
size or its working size with ``model.inference_max_side``). The JSON metadata (sizes, inputs, the config)
is the model's ``metadata_props["prjax"]`` (:func:`read_onnx_metadata`). What the graph does not compute
runs on the host, in numpy / OpenCV / SciPy with the functions :func:`prjax.model.inference_fn` uses:
:func:`onnx_inputs` (working-size resize, the linear prior) and :func:`onnx_outputs` (resize back);
:class:`OnnxModel` runs a file in ONNX Runtime with both.
"""
from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import io
import json
import logging
import math
import pathlib
import zipfile
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from prjax import portable
from prjax.config import config_from_dict, config_to_dict
from prjax.data import units
from prjax.errors import DataError, ExportError, OutputError, UsageError
from prjax.model import (INFERENCE_KEYS, forward, inference_outputs, planes_for, prior_dense_for, resize_inputs,
                         resize_outputs, working_size)
from prjax.paths import absolute

FORMAT = "prjax-jaxexport"
VERSION = 1

__all__ = ["ExportedModel", "OnnxModel", "check_out_file", "export_checkpoint", "export_onnx", "is_export",
           "load_exported", "onnx_inputs", "onnx_outputs", "onnx_spec", "read_onnx_metadata", "save_exported",
           "save_onnx"]


def export_checkpoint(ck, height: int, width: int, platforms: Sequence[str] | None = None):
    """``(jax.export.Exported, flat weights, metadata)`` for a :class:`prjax.checkpoint.Checkpoint`."""
    height, width = int(height), int(width)
    if height < 1 or width < 1:
        raise UsageError(f"--height and --width must be positive, got {height}x{width}")
    leaves, treedef = jax.tree.flatten(ck.variables)
    model, mc = ck.model, ck.config.model
    host = [f"model.{k}={mc.get(k)!r}" for k, off in (("prior_fill", "pushpull"), ("inference_max_side", 0))
            if mc.get(k, off) != off]
    if host:
        raise UsageError(f"{', '.join(host)} run on the host around the network and cannot be in a jax.export "
                         "file: use --format onnx (its helper prjax.export.onnx_inputs runs them on the host), or "
                         "export the network alone with --config.model.prior_fill=pushpull "
                         "--config.model.inference_max_side=0 (then resize your frames and points yourself)")

    def infer(weights, rgb, sparse):
        out = forward(model, mc, jax.tree.unflatten(treedef, weights), rgb, sparse)
        return inference_outputs(out, sparse, INFERENCE_KEYS)

    (b,) = jax.export.symbolic_shape("b")
    specs = ([jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype) for x in leaves],
             jax.ShapeDtypeStruct((b, height, width, 3), jnp.float32),
             jax.ShapeDtypeStruct((b, height, width, 1), jnp.float32))
    plats = tuple(platforms) if platforms else None
    try:
        exp = jax.export.export(jax.jit(infer), platforms=plats)(*specs)
    except ValueError as e:
        raise UsageError(f"export failed: {e}") from e
    cfg = config_to_dict(ck.config)
    outputs = _out_names(exp)
    meta = {
        "format": FORMAT, "version": VERSION,
        "model": mc.name, "num_planes": int(mc.num_planes), "plane_setup": mc.plane_setup,
        "min_depth": float(mc.min_depth), "max_depth": float(mc.max_depth),
        "planes": ("computed inside from the sparse input: pr.make_planes(sparse, num_planes, plane_setup, "
                   "min_depth, max_depth)") if mc.name == "prnet" else None,
        "height": height, "width": width,
        "inputs": {"weights": f"list of {len(leaves)} arrays (weights.npz, in order)",
                   "rgb": ["b", height, width, 3, "float32 in [0, 1]"],
                   "sparse": ["b", height, width, 1, "float32 metres, 0 = no measurement"]},
        "outputs": outputs,
        "batch": "symbolic (any b >= 1); height and width fixed",
        "platforms": list(exp.platforms),
        "checkpoint": str(ck.path), "step": int(ck.step),
        "jax_version": jax.__version__,
        "calling_convention_version": int(exp.calling_convention_version),
        "config": cfg,
    }
    return exp, [np.asarray(x) for x in leaves], meta


def _out_names(exp) -> list[str]:
    dummy = jax.tree.unflatten(exp.out_tree, list(range(len(exp.out_avals))))
    names = []
    for k, i in dummy.items():
        aval = exp.out_avals[i]
        names.append(f"{k}: {aval.dtype}{list(map(str, aval.shape))}")
    return names


def is_export(path) -> bool:
    """Whether ``path`` is a file this module wrote: a zip whose ``metadata.json`` names :data:`FORMAT`, or an
    ONNX model with prjax's metadata (:func:`read_onnx_metadata`)."""
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read("metadata.json")).get("format") == FORMAT
    except Exception:  # noqa: BLE001 -- not a zip, no metadata, not JSON, unreadable: not an export
        pass
    try:
        read_onnx_metadata(path)
        return True
    except Exception:  # noqa: BLE001 -- not ONNX, not prjax's, or the onnx package is missing
        return False


def check_out_file(path, overwrite: bool = False, suffix: str = ".jaxexport") -> pathlib.Path:
    """``--out`` as an absolute path the export may be written to, else a :class:`UsageError`: a folder, a
    path under a regular file, or an existing file that is not an earlier prjax export (replaced only with
    ``overwrite``; the rule of predict's output folder: prjax replaces its own files, nobody else's). ``suffix``:
    the format's file name ending, in the name suggested for a folder (``.jaxexport``, ``.onnx``)."""
    p = absolute(path)
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"--out {p}: {parent} is a file, not a directory")
            break
    if p.is_dir():
        raise UsageError(f"--out {p} is a folder: give the export's file name, e.g. {p / ('model' + suffix)}")
    if p.exists() and not overwrite and not is_export(p):
        raise UsageError(f"--out {p} exists and is not a prjax export: pass --overwrite to replace it, or "
                         "choose another name")
    return p


def save_exported(path, exp, weights, meta, overwrite: bool = False) -> pathlib.Path:
    """Write the zip archive described in the module docstring (as ``<path>.tmp``, renamed to ``path``
    when complete; removed on any failure, so a failed export leaves no partial file, and an
    earlier file at ``path`` stays as it was). ``path`` is checked by :func:`check_out_file` first: an
    existing file that is not a prjax export is replaced only with ``overwrite``."""
    check_out_file(path, overwrite)
    try:
        blob = bytes(exp.serialize())
    except ImportError as e:  # jax needs the optional 'flatbuffers' package to serialise
        raise OutputError(f"cannot serialise the export: {e} (pip install flatbuffers)") from e
    p = absolute(path)
    buf = io.BytesIO()
    np.savez(buf, **{f"w{i:05d}": w for i, w in enumerate(weights)})
    tmp = p.with_name(p.name + ".tmp")
    done = False
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as z:
            z.writestr("metadata.json", json.dumps(meta, indent=2, default=str))
            z.writestr("exported.bin", blob)
            z.writestr("weights.npz", buf.getvalue())
        tmp.replace(p)
        done = True
    except OSError as e:
        raise OutputError(f"cannot write the export {p}: {e}") from e
    finally:
        if not done:            # any failure (disk full, a folder at --out, Ctrl-C): no half-written file stays
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
    return p


class ExportedModel:
    """A deserialised export: ``model(rgb, sparse) -> dict`` of numpy-convertible arrays."""

    def __init__(self, exported, weights, metadata: dict):
        self.exported = exported
        self.weights = [jax.numpy.asarray(w) for w in weights]
        self.metadata = metadata
        self.height, self.width = int(metadata["height"]), int(metadata["width"])
        self._call = jax.jit(exported.call)

    def __call__(self, rgb, sparse) -> dict:
        rgb = np.asarray(rgb, np.float32)
        sparse = np.asarray(sparse, np.float32)
        if rgb.ndim == 3:
            rgb, sparse = rgb[None], sparse[None] if sparse.ndim == 3 else sparse[None, ..., None]
        if sparse.ndim == 3:
            sparse = sparse[..., None]
        want = (self.height, self.width)
        if rgb.shape[1:] != want + (3,) or sparse.shape != rgb.shape[:3] + (1,):
            raise ValueError(f"this export takes rgb (b, {want[0]}, {want[1]}, 3) and sparse (b, {want[0]}, "
                             f"{want[1]}, 1); got {rgb.shape} and {sparse.shape} (export again with "
                             "--height/--width for another size)")
        return self._call(self.weights, rgb, sparse)


def load_exported(path) -> ExportedModel:
    """Read an export written by :func:`save_exported` (the format needs only jax and numpy)."""
    p = absolute(path)
    if not p.is_file():
        raise FileNotFoundError(f"no exported model at {p}")
    try:
        with zipfile.ZipFile(p) as z:
            meta = json.loads(z.read("metadata.json"))
            blob = z.read("exported.bin")
            npz = np.load(io.BytesIO(z.read("weights.npz")))
            weights = [npz[f"w{i:05d}"] for i in range(len(npz.files))]
    except (zipfile.BadZipFile, KeyError) as e:
        raise ValueError(f"{p} is not a prjax export ({e})") from e
    if meta.get("format") != FORMAT:
        raise ValueError(f"{p} is not a prjax export (format {meta.get('format')!r})")
    return ExportedModel(jax.export.deserialize(bytearray(blob)), weights, meta)


# ============================================================================ ONNX
# ``--format onnx``: the same network as an ONNX graph for ONNX Runtime / TensorRT, through the converter
# jax2onnx (its primitive plugins only: the network is traced by JAX first, see _flat_jaxpr). Optional packages:
ONNX_INSTALL = 'pip install -c constraints.txt -e ".[onnx]" && pip install -c constraints.txt --no-deps jax2onnx'
ONNX_FORMAT = "prjax-onnx"
ONNX_VERSION = 1
ONNX_OPSET = 23
ONNX_METADATA_KEY = "prjax"      # metadata_props entry holding the JSON metadata
FOLD_MIN_ELEMENTS = 1 << 16      # constant folding: results up to this size (or their largest input's) are stored


def _onnx_packages():
    """(jax2onnx, onnx), or an :class:`ExportError` saying how to install them."""
    try:
        import jax2onnx  # noqa: PLC0415 -- optional: only --format onnx needs it
        import onnx  # noqa: PLC0415
    except ImportError as e:
        raise ExportError(f"--format onnx needs the optional packages onnx, onnx-ir and jax2onnx ({e.name} is not "
                          f"installed): {ONNX_INSTALL}") from e
    return jax2onnx, onnx


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "?"


def onnx_spec(model_config, height: int, width: int) -> dict:
    """What an ONNX export of a network with ``model_config`` for frames of ``height`` x ``width`` holds:
    the graph's fixed size (the frame's, or its working size with ``model.inference_max_side``), its inputs
    (``prior`` only with ``model.prior_fill="linear"``) and outputs (``confidence`` for PR-Net)."""
    height, width = int(height), int(width)
    if height < 1 or width < 1:
        raise UsageError(f"--height and --width must be positive, got {height}x{width}")
    mc = model_config
    max_side = int(mc.get("inference_max_side", 0) or 0)
    gh, gw = working_size(height, width, max_side)
    prior = (mc.name == "prnet" and mc.get("prior", "none") == "pyramid"
             and mc.get("prior_fill", "pushpull") == "linear")
    return {"frame_height": height, "frame_width": width, "height": gh, "width": gw,
            "inference_max_side": max_side, "prior_fill": mc.get("prior_fill", "pushpull") if prior else None,
            "inputs": ["rgb", "sparse"] + (["prior"] if prior else []),
            "outputs": ["depth", "confidence"] if mc.name == "prnet" else ["depth"]}


def _inner_jaxpr(eqn):
    """The ClosedJaxpr a call-like equation runs (jit, custom_jvp/vjp: inference needs no derivative), else None."""
    if eqn.primitive.name in ("custom_jvp_call", "custom_vjp_call"):
        return eqn.params["call_jaxpr"]
    if eqn.primitive.name in ("jit", "pjit", "closed_call"):
        return eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
    return None


def _read(env, v):
    return v.val if isinstance(v, jax.extend.core.Literal) else env[v]


def _run(eqns, env: dict) -> dict:
    """Bind ``eqns`` in order, reading their inputs from and writing their outputs to ``env`` (Var -> value),
    with every call-like equation inlined: under ``jax.make_jaxpr`` a flat jaxpr of primitives."""
    for eqn in eqns:
        ins = [_read(env, v) for v in eqn.invars]
        inner = _inner_jaxpr(eqn)
        if inner is not None:
            sub = dict(zip(inner.jaxpr.constvars, inner.consts))
            sub.update(zip(inner.jaxpr.invars, ins))
            _run(inner.jaxpr.eqns, sub)
            outs = [_read(sub, v) for v in inner.jaxpr.outvars]
        else:
            params = eqn.primitive.get_bind_params(eqn.params)
            subfuns, params = params if isinstance(params, tuple) else ([], params)
            outs = eqn.primitive.bind(*subfuns, *ins, **params)
            outs = outs if eqn.primitive.multiple_results else [outs]
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, jax.extend.core.DropVar):
                env[v] = x
    return env


def _size(v) -> int | None:
    shape = getattr(v.aval, "shape", None)
    if shape is None or not all(isinstance(d, (int, np.integer)) for d in shape):
        return None
    return math.prod(shape)


def _fold_constants(closed):
    """The same function with every equation on known values only (weights, literals, earlier ones) computed
    now, in one compiled call (constant folding: batch-norm scales, plane-count tables, resize weights), when
    its result is no larger than its largest input or :data:`FOLD_MIN_ELEMENTS` (a broadcast of a weight to an
    activation's shape stays an op). ``dim_as_value`` (a symbolic size) is never folded."""
    jaxpr = closed.jaxpr
    known = {v: _size(v) for v in jaxpr.constvars}
    folded, rest = [], []
    for eqn in jaxpr.eqns:
        ins = [v for v in eqn.invars if not isinstance(v, jax.extend.core.Literal)]
        sizes = [_size(v) for v in eqn.outvars]
        ok = (not eqn.effects and eqn.primitive.name != "dim_as_value" and all(v in known for v in ins)
              and None not in sizes
              and max(sizes, default=0) <= max([FOLD_MIN_ELEMENTS] + [known[v] or 0 for v in ins]))
        if ok:
            folded.append(eqn)
            known.update((v, n) for v, n in zip(eqn.outvars, sizes) if not isinstance(v, jax.extend.core.DropVar))
        else:
            rest.append(eqn)

    def is_known(v):
        return not isinstance(v, jax.extend.core.Literal) and v in known

    needed = list(dict.fromkeys([v for e in rest for v in e.invars if is_known(v)]
                                + [v for v in jaxpr.outvars if is_known(v)]))

    def compute(consts):
        env = _run(folded, dict(zip(jaxpr.constvars, consts)))
        return [env[v] for v in needed]

    values = jax.jit(compute)(list(closed.consts))

    def remaining(*xs):
        env = dict(zip(needed, values))
        env.update(zip(jaxpr.invars, xs))
        _run(rest, env)
        return [_read(env, v) for v in jaxpr.outvars]

    return jax.make_jaxpr(remaining)(*[jax.ShapeDtypeStruct(v.aval.shape, v.aval.dtype) for v in jaxpr.invars])


def _primitives(jaxpr) -> list[str]:
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            names.update(_primitives(sub))
    return sorted(names)


def _flat_jaxpr(fn, specs):
    """``fn`` traced with the export-only formulations (:mod:`prjax.portable`), flattened and constant-folded."""
    with portable.portable():
        traced = jax.make_jaxpr(fn)(*specs)

    def inline(*xs):
        env = dict(zip(traced.jaxpr.constvars, traced.consts))
        env.update(zip(traced.jaxpr.invars, xs))
        _run(traced.jaxpr.eqns, env)
        return [_read(env, v) for v in traced.jaxpr.outvars]

    return _fold_constants(jax.make_jaxpr(inline)(*specs))


def check_onnx_support(jaxpr) -> None:
    """:class:`ExportError` naming (in one line) every primitive of ``jaxpr`` the converter has no conversion for."""
    jax2onnx, _ = _onnx_packages()
    from jax2onnx.plugins.plugin_system import PLUGIN_REGISTRY, import_all_plugins  # noqa: PLC0415

    with _quiet_converter():
        import_all_plugins()
    missing = [p for p in _primitives(jaxpr) if p not in PLUGIN_REGISTRY]
    if missing:
        raise ExportError(f"cannot export to ONNX: jax2onnx {_version('jax2onnx')} has no conversion for the JAX "
                          f"primitive{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}")


@contextlib.contextmanager
def _quiet_converter():
    """jax2onnx and onnx_ir log a warning per skipped optional plugin and per untyped constant: debug noise."""
    loggers = [logging.getLogger(n) for n in ("jax2onnx", "onnx_ir", "onnxscript")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)


def export_onnx(ck, height: int, width: int, batch: int = 1):
    """``(onnx.ModelProto, metadata)``: the eval-mode network of a :class:`prjax.checkpoint.Checkpoint` as an
    ONNX graph for frames of ``height`` x ``width`` (see :func:`onnx_spec`; the weights are stored in the
    graph). Inputs ``rgb`` (B, h, w, 3) in [0, 1], ``sparse`` (B, h, w, 1) metres (0 = none) and, with
    ``model.prior_fill="linear"``, ``prior`` (B, h, w, 1) metres (:func:`onnx_inputs` computes it); outputs
    ``depth`` (B, h, w, 1) metres and, for PR-Net, ``confidence`` (B, h, w, 1). B = ``batch``, h and w are fixed
    (jax2onnx 0.17's Pad conversion cannot take a symbolic batch dimension)."""
    jax2onnx, onnx = _onnx_packages()
    spec = onnx_spec(ck.config.model, height, width)
    model, mc, variables = ck.model, ck.config.model, ck.variables
    names, outs = spec["inputs"], spec["outputs"]

    def graph(*xs):
        a = dict(zip(names, xs))
        out = forward(model, mc, variables, a["rgb"], a["sparse"], prior_dense=a.get("prior"))
        return tuple(out[k] for k in outs)

    b = int(batch)
    if b < 1:
        raise UsageError(f"--batch must be positive, got {b}")
    channels = {"rgb": 3, "sparse": 1, "prior": 1}
    specs = [jax.ShapeDtypeStruct((b, spec["height"], spec["width"], channels[n]), jnp.float32) for n in names]
    flat = _flat_jaxpr(graph, specs)
    check_onnx_support(flat.jaxpr)
    with _quiet_converter():
        try:
            proto = jax2onnx.to_onnx(lambda *xs: jax.core.eval_jaxpr(flat.jaxpr, flat.consts, *xs), specs,
                                     model_name=f"prjax_{mc.name}", opset=ONNX_OPSET, return_mode="proto",
                                     input_names=names, output_names=outs)
        except NotImplementedError as e:   # a conversion the plugin of a known primitive lacks
            raise ExportError(f"cannot export to ONNX: {str(e).splitlines()[0]}") from e
    meta = {
        "format": ONNX_FORMAT, "version": ONNX_VERSION, **spec,
        "model": mc.name, "num_planes": int(mc.num_planes), "plane_setup": mc.plane_setup,
        "batch": b,
        "units": {"rgb": "float32 in [0, 1]", "sparse": "float32 metres, 0 = no measurement",
                  "prior": "float32 metres: prjax.baselines.linear_fill of the sparse input",
                  "depth": "float32 metres, > 0", "confidence": "float32, max softmax probability in [1/D, 1]"},
        "checkpoint": str(ck.path), "step": int(ck.step), "opset": ONNX_OPSET,
        "jax_version": jax.__version__, "jax2onnx_version": _version("jax2onnx"),
        "config": config_to_dict(ck.config),
    }
    proto.doc_string = (f"prjax {mc.name} (step {ck.step}): inputs {', '.join(names)} NHWC float32, outputs "
                        f"{', '.join(outs)}; metres; batch {b}, {spec['height']}x{spec['width']}")
    entry = proto.metadata_props.add()
    entry.key, entry.value = ONNX_METADATA_KEY, json.dumps(meta, default=str)
    return proto, meta


def save_onnx(path, proto, overwrite: bool = False) -> pathlib.Path:
    """Write ``proto`` as one .onnx file (weights inside), via ``<path>.tmp`` renamed when complete (a failed
    write leaves no partial file, an earlier file at ``path`` stays as it was); ``path`` as in
    :func:`check_out_file`."""
    _, onnx = _onnx_packages()
    p = check_out_file(path, overwrite, ".onnx")
    tmp = p.with_name(p.name + ".tmp")
    done = False
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        onnx.save_model(proto, str(tmp))
        tmp.replace(p)
        done = True
    except OSError as e:
        raise OutputError(f"cannot write the export {p}: {e}") from e
    finally:
        if not done:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
    return p


def _rgb01(rgb) -> np.ndarray:
    """Frames as float32 in [0, 1]: uint8 is read as 0..255 (divided by 255); float must already lie in [0, 1]."""
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8:
        return rgb.astype(np.float32) / np.float32(255.0)
    if not np.issubdtype(rgb.dtype, np.floating):
        raise DataError(f"rgb must be uint8 (0..255) or float in [0, 1], got dtype {rgb.dtype}")
    rgb = rgb.astype(np.float32)
    if rgb.size and not (np.isfinite(rgb).all() and rgb.min() >= 0.0 and rgb.max() <= 1.0):
        raise DataError(f"float rgb must lie in [0, 1], got values in [{np.nanmin(rgb):.4g}, {np.nanmax(rgb):.4g}]"
                        f"{' and NaN/inf' if not np.isfinite(rgb).all() else ''}: divide 0..255 values by 255, "
                        "or pass them as uint8")
    return rgb


def _batched(rgb, sparse):
    """(rgb, sparse) as (B, H, W, 3) float32 in [0, 1] and (B, H, W, 1) float32 metres, checked as predict checks
    its files (:func:`_rgb01`, :func:`prjax.data.units.check_sparse_arrays`); one DataError line otherwise."""
    rgb = _rgb01(rgb)
    sparse = np.asarray(sparse, np.float32)
    if rgb.ndim == 3:
        rgb, sparse = rgb[None], sparse[None]
    if sparse.ndim == 3:
        sparse = sparse[..., None]
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or sparse.shape != rgb.shape[:3] + (1,):
        raise ValueError(f"rgb must be (B, H, W, 3) or (H, W, 3) and sparse the same (B, H, W[, 1]); got "
                         f"{rgb.shape} and {sparse.shape}")
    units.check_sparse_arrays(sparse)
    return rgb, sparse


def onnx_inputs(meta: dict, rgb, sparse) -> dict:
    """The host side of an ONNX export, before the graph (numpy, OpenCV, SciPy): frames ``rgb`` (B, H, W, 3)
    uint8 (0..255) or float in [0, 1] and ``sparse`` (B, H, W, 1) metres -> the graph's feeds (float RGB outside
    [0, 1], and sparse depth that fails predict's unit checks, are one DataError line). With ``inference_max_side`` the frames
    go to the working size (:func:`prjax.model.resize_inputs`: RGB area-averaged, each point to the pixel it
    falls in); with ``prior_fill="linear"`` the ``prior`` input is the Delaunay linear interpolation of the
    points (:func:`prjax.model.prior_dense_for`). The same steps as :func:`prjax.model.inference_fn`.
    A frame whose working size is not the graph's is refused (ValueError)."""
    rgb, sparse = _batched(rgb, sparse)
    h, w = rgb.shape[1:3]
    size = working_size(h, w, int(meta.get("inference_max_side") or 0))
    want = (int(meta["height"]), int(meta["width"]))
    if size != want:
        via = f" (working size {size[0]}x{size[1]})" if size != (h, w) else ""
        raise ValueError(f"this ONNX export runs at {want[0]}x{want[1]} (exported for {meta['frame_height']}x"
                         f"{meta['frame_width']} frames; height and width are fixed); got {h}x{w} frames{via}: "
                         f"export again with --height {h} --width {w}")
    if size != (h, w):
        rgb, sparse = resize_inputs(rgb, sparse, size)
    feeds = {"rgb": rgb, "sparse": sparse}
    if "prior" in meta["inputs"]:
        feeds["prior"] = prior_dense_for(sparse)
    return feeds


def onnx_outputs(meta: dict, outputs, sparse) -> dict:
    """The host side after the graph: its outputs (a list in ``meta["outputs"]`` order, or a dict) as a dict at
    the frames' size. ``sparse``: the frames' sparse input (B, H, W[, 1]) metres, as given to :func:`onnx_inputs`
    (required: it sets the frame size, and a PR-Net's depth keeps the measured value at every point beyond the
    model's range, as :func:`prjax.model.inference_outputs` does, the planes recomputed here from it with the
    exported config). When the graph ran at a working size the outputs are resized back (bilinear,
    :func:`prjax.model.resize_outputs`)."""
    sp = np.asarray(sparse, np.float32)
    if sp.ndim not in (2, 3, 4):
        raise TypeError(f"onnx_outputs(meta, outputs, sparse) takes the frames' sparse input (B, H, W[, 1]) "
                        f"metres, not a frame size (got shape {sp.shape}): it keeps the measured points")
    if sp.ndim == 2 or (sp.ndim == 3 and sp.shape[-1] == 1):    # one frame: (H, W) or (H, W, 1)
        sp = sp[None]
    sp = sp if sp.ndim == 4 else sp[..., None]
    out = dict(outputs) if isinstance(outputs, dict) else dict(zip(meta["outputs"], outputs))
    out = {k: np.asarray(v) for k, v in out.items()}
    frame_size = sp.shape[1:3]
    if tuple(frame_size) != (int(meta["height"]), int(meta["width"])):
        out = resize_outputs(out, tuple(frame_size))
    if "confidence" in out:
        mc = config_from_dict(meta["config"]).model
        out["depth"] = np.asarray(inference_outputs({"depth": out["depth"], "planes": planes_for(sp, mc)}, sp,
                                                    ("depth",))["depth"])
    return out


def read_onnx_metadata(path) -> dict:
    """The JSON metadata of a prjax .onnx file (needs only the ``onnx`` package)."""
    _, onnx = _onnx_packages()
    p = absolute(path)
    if not p.is_file():
        raise FileNotFoundError(f"no ONNX model at {p}")
    try:
        model = onnx.load_model(str(p), load_external_data=False)
    except Exception as e:  # noqa: BLE001 -- protobuf raises its own DecodeError
        raise ValueError(f"{p} is not an ONNX model ({type(e).__name__}: {e})") from e
    props = {m.key: m.value for m in model.metadata_props}
    if ONNX_METADATA_KEY not in props:
        raise ValueError(f"{p} is an ONNX model but not a prjax export (no '{ONNX_METADATA_KEY}' metadata)")
    return json.loads(props[ONNX_METADATA_KEY])


class OnnxModel:
    """A prjax .onnx file in ONNX Runtime with its host-side steps: ``model(rgb, sparse) -> dict`` of numpy
    arrays at the frame's size (``depth`` metres, ``confidence``), as :func:`prjax.model.inference_fn` gives,
    for frames (B, H, W, 3) / (B, H, W, 1) of any batch size B (or one frame without the batch axis).

    ``threads``: ONNX Runtime's intra-op threads (default: its own choice, all cores). The session runs without
    ONNX Runtime's memory-pattern pre-allocation (``enable_mem_pattern=False``)."""

    def __init__(self, path, threads: int | None = None):
        try:
            import onnxruntime as ort  # noqa: PLC0415 -- optional
        except ImportError as e:
            raise ExportError(f"running an ONNX export needs onnxruntime: {ONNX_INSTALL}") from e
        p = absolute(path)
        self.metadata = read_onnx_metadata(p)
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        opts.enable_mem_pattern = False   # half the peak memory at 1216x352, same speed (bench/RESULTS.md)
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
        self.height, self.width = int(self.metadata["height"]), int(self.metadata["width"])

    def run(self, feeds: dict) -> list:
        """The graph alone: feeds at the graph's size -> outputs in ``metadata["outputs"]`` order."""
        return self.session.run(self.metadata["outputs"], feeds)

    def __call__(self, rgb, sparse) -> dict:
        """Any number of frames: run in chunks of the graph's fixed batch (the last one padded with copies of
        its last frame, dropped again)."""
        rgb, sparse = _batched(rgb, sparse)
        feeds = onnx_inputs(self.metadata, rgb, sparse)
        b, n = int(self.metadata.get("batch", 1)), rgb.shape[0]
        chunks = []
        for lo in range(0, n, b):
            part = {k: v[lo:lo + b] for k, v in feeds.items()}
            short = b - len(part["rgb"])
            if short:
                part = {k: np.concatenate([v] + [v[-1:]] * short) for k, v in part.items()}
            chunks.append([o[:b - short] for o in self.run(part)])
        outs = [np.concatenate(c) for c in zip(*chunks)]
        return onnx_outputs(self.metadata, outs, sparse)

