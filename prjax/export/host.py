"""The host side of an ONNX export (numpy, OpenCV, SciPy), with the functions :func:`prjax.readout.inference_fn` uses:
the frames checked and brought to the graph's feeds (:func:`onnx_inputs`: uint8 or [0, 1] RGB, predict's checks of
the sparse depth, the working size, the linear prior), the outputs back at the frame's size with the measured points
kept (:func:`onnx_outputs`), and both around an ONNX Runtime session (:class:`OnnxModel`). Overview:
:mod:`prjax.export`."""
from __future__ import annotations

import numpy as np

from prjax.config import config_from_dict
from prjax.data import units
from prjax.data.io import working_size
from prjax.errors import DataError, ExportError
from prjax.export.files import ONNX_INSTALL, read_onnx_metadata
from prjax.model import planes_for
from prjax.paths import absolute
from prjax.readout import inference_outputs, prior_dense_for, resize_inputs, resize_outputs

__all__ = ["OnnxModel", "onnx_inputs", "onnx_outputs"]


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
    [0, 1], and sparse depth that fails predict's unit checks, are one DataError line). With
    ``inference_max_side`` the frames go to the working size (:func:`prjax.readout.resize_inputs`: RGB
    area-averaged, each point to the pixel it falls in); with ``prior_fill="linear"`` the ``prior`` input is the Delaunay linear interpolation of the
    points (:func:`prjax.readout.prior_dense_for`). The same steps as :func:`prjax.readout.inference_fn`.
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
    model's range, as :func:`prjax.readout.inference_outputs` does, the planes recomputed here from it with the
    exported config). When the graph ran at a working size the outputs are resized back (bilinear,
    :func:`prjax.readout.resize_outputs`)."""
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

class OnnxModel:
    """A prjax .onnx file in ONNX Runtime with its host-side steps: ``model(rgb, sparse) -> dict`` of numpy
    arrays at the frame's size (``depth`` metres, ``confidence``), as :func:`prjax.readout.inference_fn` gives,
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
