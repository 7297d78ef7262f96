"""``--format onnx``: the eval-mode network as one ONNX graph (opset :data:`~prjax.export.files.ONNX_OPSET`, the
weights inside) through jax2onnx: what it holds (:func:`onnx_spec`), the converter's coverage
(:func:`check_onnx_support`), the export (:func:`export_onnx`) and the file (:func:`save_onnx`). Overview and the
host-side steps: :mod:`prjax.export`, :mod:`prjax.export.host`."""
from __future__ import annotations

import contextlib
import json
import logging
import pathlib

import jax
import jax.numpy as jnp

from prjax.config import config_to_dict
from prjax.data.io import working_size
from prjax.errors import ExportError, OutputError, UsageError
from prjax.export.files import (ONNX_FORMAT, ONNX_METADATA_KEY, ONNX_OPSET, ONNX_VERSION, _onnx_packages, _version,
                                check_out_file)
from prjax.export.flatten import _flat_jaxpr, _primitives
from prjax.model import forward

__all__ = ["check_onnx_support", "export_onnx", "onnx_spec", "save_onnx"]


def onnx_spec(model_config, height: int, width: int) -> dict:
    """What an ONNX export of a network with ``model_config`` for frames of ``height`` x ``width`` holds:
    the graph's fixed size (the frame's, or its working size with ``model.inference_max_side``), its inputs
    (``prior`` only with ``model.prior_fill="linear"``) and outputs (``confidence`` for PR-Net)."""
    height, width = int(height), int(width)
    if height < 1 or width < 1:
        raise UsageError(f"--height and --width must be positive, got {height}x{width}")
    mc = model_config
    if mc.get("inference_scales") or mc.get("inference_flat_spread"):
        raise UsageError(f"model.inference_scales={tuple(mc.get('inference_scales') or ())} / model.inference_flat_spread="
                         f"{mc.get('inference_flat_spread')} run the network at several sizes on the host and are not in "
                         "an ONNX graph: export the single-size network with --config.model.inference_scales='()' "
                         "--config.model.inference_flat_spread=0")
    if mc.get("gate_spread"):
        raise UsageError("model.gate_spread feeds the gate the flatness of the points' Delaunay triangles, an input "
                         "the ONNX export does not provide: export a network without it")
    max_side = int(mc.get("inference_max_side", 0) or 0)
    gh, gw = working_size(height, width, max_side)
    prior = (mc.name == "prnet" and mc.get("prior", "none") == "pyramid"
             and mc.get("prior_fill", "pushpull") == "linear")
    return {"frame_height": height, "frame_width": width, "height": gh, "width": gw,
            "inference_max_side": max_side, "prior_fill": mc.get("prior_fill", "pushpull") if prior else None,
            "inputs": ["rgb", "sparse"] + (["prior"] if prior else []),
            "outputs": ["depth", "confidence"] if mc.name == "prnet" else ["depth"]}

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
