"""Serialise the inference function with ``jax.export`` (StableHLO), loadable without prjax's model code.

    python -m prjax.export --checkpoint runs/nyu --out prnet_nyu.jaxexport --height 228 --width 304
    python -m prjax.export --checkpoint runs/kitti --out prnet_kitti.jaxexport --height 352 --width 1216 \\
        --platforms cpu,cuda

What is exported: ``f(weights, rgb, sparse) -> {"depth", "plane_index", "confidence", "planes"}``
(regression networks: ``{"depth"}``), the eval-mode forward pass of
:func:`prjax.model.forward`, with the planes computed inside from the sparse input
(``pr.make_planes``, the config's setup and depth range), and the read-out of
:func:`prjax.readout.inference_outputs` (as predict: the measured value at a sparse point beyond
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
(:func:`prjax.export.flatten._flat_jaxpr`); :func:`check_onnx_support` names any primitive the converter lacks; jax2onnx
converts the flat jaxpr with its primitive plugins only. Inputs ``rgb`` (B, h, w, 3) in [0, 1], ``sparse``
(B, h, w, 1) metres and, with ``model.prior_fill="linear"``, ``prior`` (B, h, w, 1) metres; outputs
``depth`` (B, h, w, 1) metres and (PR-Net) ``confidence``. B, h and w are **fixed** (``--batch``, the frame
size or its working size with ``model.inference_max_side``). The JSON metadata (sizes, inputs, the config)
is the model's ``metadata_props["prjax"]`` (:func:`read_onnx_metadata`). What the graph does not compute
runs on the host, in numpy / OpenCV / SciPy with the functions :func:`prjax.readout.inference_fn` uses:
:func:`onnx_inputs` (working-size resize, the linear prior) and :func:`onnx_outputs` (resize back);
:class:`OnnxModel` runs a file in ONNX Runtime with both.

One module per job; this package re-exports their public names (``from prjax.export import OnnxModel``):

* :mod:`prjax.export.files`: the formats' names, the ONNX packages, the metadata of a .onnx file, ``--out``;
* :mod:`prjax.export.jax_format`: the ``jax.export`` file (write, read back);
* :mod:`prjax.export.flatten`: the traced network as a flat, constant-folded jaxpr (for the converter);
* :mod:`prjax.export.onnx_format`: the ONNX graph and its file;
* :mod:`prjax.export.host`: the host-side steps around the graph and :class:`OnnxModel`.

No submodule imports this package (imports only go downwards).
"""
from __future__ import annotations

from prjax.export.files import (FORMAT, ONNX_FORMAT, ONNX_INSTALL, ONNX_METADATA_KEY, ONNX_OPSET, ONNX_VERSION, VERSION,
                                check_out_file, is_export, read_onnx_metadata)
from prjax.export.files import _onnx_packages  # noqa: F401 -- the names tests reach through the package
from prjax.export.flatten import FOLD_MIN_ELEMENTS, _flat_jaxpr, _primitives  # noqa: F401
from prjax.export.host import OnnxModel, onnx_inputs, onnx_outputs
from prjax.export.jax_format import ExportedModel, export_checkpoint, load_exported, save_exported
from prjax.export.onnx_format import check_onnx_support, export_onnx, onnx_spec, save_onnx

__all__ = ["FORMAT", "ONNX_FORMAT", "ONNX_INSTALL", "ONNX_METADATA_KEY", "ONNX_OPSET", "ONNX_VERSION", "VERSION",
           "ExportedModel", "OnnxModel", "check_onnx_support", "check_out_file", "export_checkpoint", "export_onnx",
           "is_export", "load_exported", "onnx_inputs", "onnx_outputs", "onnx_spec", "read_onnx_metadata",
           "save_exported", "save_onnx"]
