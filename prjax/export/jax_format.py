"""``--format jaxexport``: the inference function serialised with ``jax.export`` (StableHLO) and its weights in one
zip archive (:func:`export_checkpoint`, :func:`save_exported`), read back with jax and numpy alone
(:func:`load_exported`, :class:`ExportedModel`). The format: :mod:`prjax.export`."""
from __future__ import annotations

import contextlib
import io
import json
import pathlib
import zipfile
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from prjax.config import config_to_dict
from prjax.errors import OutputError, UsageError
from prjax.export.files import FORMAT, VERSION, check_out_file
from prjax.model import forward
from prjax.paths import absolute
from prjax.readout import INFERENCE_KEYS, inference_outputs

__all__ = ["ExportedModel", "export_checkpoint", "load_exported", "save_exported"]


def export_checkpoint(ck, height: int, width: int, platforms: Sequence[str] | None = None):
    """``(jax.export.Exported, flat weights, metadata)`` for a :class:`prjax.checkpoint.Checkpoint`."""
    height, width = int(height), int(width)
    if height < 1 or width < 1:
        raise UsageError(f"--height and --width must be positive, got {height}x{width}")
    leaves, treedef = jax.tree.flatten(ck.variables)
    model, mc = ck.model, ck.config.model
    host = [f"model.{k}={mc.get(k)!r}" for k, off in (("prior_fill", "pushpull"), ("inference_max_side", 0),
                                                     ("inference_scales", ()), ("inference_flat_spread", 0.0))
            if (mc.get(k) or off) != off]
    if host:
        raise UsageError(f"{', '.join(host)} run on the host around the network and cannot be in a jax.export "
                         "file: use --format onnx (its helper prjax.export.onnx_inputs runs model.prior_fill and "
                         "model.inference_max_side on the host; the multi-size read-out it refuses too), "
                         "or export the network alone with --config.model.prior_fill=pushpull "
                         "--config.model.inference_max_side=0 --config.model.inference_scales='()' "
                         "--config.model.inference_flat_spread=0 (then resize your frames and points yourself)")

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
