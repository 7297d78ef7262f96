"""The export files: their formats' names and versions, the ONNX packages (optional), the JSON metadata of a
prjax .onnx file (:func:`read_onnx_metadata`), whether a file is a prjax export (:func:`is_export`) and the rule
for ``--out`` (:func:`check_out_file`). Overview: :mod:`prjax.export`."""
from __future__ import annotations

import importlib.metadata
import json
import pathlib
import zipfile

from prjax.errors import ExportError, UsageError
from prjax.paths import absolute

FORMAT = "prjax-jaxexport"
VERSION = 1
# ``--format onnx``: the same network as an ONNX graph for ONNX Runtime / TensorRT, through the converter
# jax2onnx (its primitive plugins only: the network is traced by JAX first, prjax.export.flatten). Optional packages:
ONNX_INSTALL = 'pip install -c constraints.txt -e ".[onnx]" && pip install -c constraints.txt --no-deps jax2onnx'
ONNX_FORMAT = "prjax-onnx"
ONNX_VERSION = 1
ONNX_OPSET = 23
ONNX_METADATA_KEY = "prjax"      # metadata_props entry holding the JSON metadata

__all__ = ["FORMAT", "ONNX_FORMAT", "ONNX_INSTALL", "ONNX_METADATA_KEY", "ONNX_OPSET", "ONNX_VERSION", "VERSION",
           "check_out_file", "is_export", "read_onnx_metadata"]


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
