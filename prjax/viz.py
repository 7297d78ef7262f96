"""Pictures: colour maps, prediction panels, 16-bit depth PNGs and training curves.

Host side only (numpy + OpenCV + matplotlib). Matplotlib is used through its
object-oriented API with the Agg canvas, never through ``pyplot``, so importing
this module neither needs a display nor changes the process-wide backend.

Conventions: depth in metres, 0 (or anything not finite / <= 0) = invalid and
drawn black; images are ``(H, W, 3)`` uint8 RGB; inputs may be ``(H, W)`` or
``(H, W, 1)``. Units change only at the edges: :func:`save_depth_png16` writes
the KITTI convention ``uint16 = round(metres x 256)``.
"""
from __future__ import annotations

import json
import math
import os
import pathlib
import struct
import zlib
from typing import Iterable, Mapping, Sequence

import cv2
import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "colorize_confidence",
    "colorize_depth",
    "colorize_error",
    "colorize_planes",
    "colour_bar",
    "depth_range",
    "depth_range_note",
    "DEPTH_PERCENTILES",
    "draw_sparse",
    "error_range",
    "panel_tiles",
    "plot_curves",
    "prediction_panel",
    "png_text",
    "save_depth_png16",
    "save_png",
    "tile_images",
]

PNG16_SCALE = 256.0
PANEL_BACKGROUND = 110   # grey grid lines and empty cells of a panel: black "no data" pixels stay inside their tile


# ----------------------------------------------------------------------------- helpers
def figure(width: float, height: float, dpi: int = 90) -> Figure:
    """A matplotlib Figure on the Agg canvas (no pyplot, no display), ``width`` x ``height`` inches."""
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig



def _lut(cmap: str, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 RGB look-up table of a matplotlib colour map (``"name_r"`` reverses)."""
    try:
        cm = matplotlib.colormaps[cmap]
    except KeyError as e:
        raise ValueError(f"unknown matplotlib colour map {cmap!r}") from e
    rgba = cm(np.linspace(0.0, 1.0, n))
    return np.round(rgba[:, :3] * 255.0).astype(np.uint8)


def _as_map(x, name: str) -> np.ndarray:
    """(H, W) or (H, W, 1) -> (H, W) float array."""
    a = np.asarray(x)
    if a.ndim == 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W) or (H, W, 1), got {np.shape(x)}")
    return a


def _as_rgb_uint8(rgb, name: str = "rgb") -> np.ndarray:
    """(H, W, 3) uint8, or float in [0, 1] -> (H, W, 3) uint8; (H, W) grey is expanded."""
    a = np.asarray(rgb)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {a.shape}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if np.issubdtype(a.dtype, np.floating):
        a = np.nan_to_num(a.astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0)
        return np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {a.dtype}")


def _valid_depth(d: np.ndarray) -> np.ndarray:
    return np.isfinite(d) & (d > 0)


def _apply_lut(values: np.ndarray, valid: np.ndarray, vmin: float, vmax: float, cmap: str) -> np.ndarray:
    lut = _lut(cmap)
    span = vmax - vmin if vmax > vmin else 1.0
    t = np.clip((np.where(valid, values, vmin) - vmin) / span, 0.0, 1.0)
    idx = np.round(t * (len(lut) - 1)).astype(np.int64)
    out = lut[idx]
    out[~valid] = 0
    return out


def _range(values: np.ndarray, valid: np.ndarray, vmin, vmax) -> tuple[float, float]:
    if vmin is None or vmax is None:
        if valid.any():
            v = values[valid]
            lo, hi = float(v.min()), float(v.max())
        else:
            lo, hi = 0.0, 1.0
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    return float(vmin), float(vmax)


# ----------------------------------------------------------------------------- colour maps
def colorize_depth(depth, vmin: float | None = None, vmax: float | None = None, cmap: str = "jet") -> np.ndarray:
    """Depth (H, W[, 1]) in metres -> (H, W, 3) uint8 RGB; invalid (<= 0, not finite) = black.

    ``vmin`` / ``vmax`` default to the range of the valid pixels. Use the same
    values for every depth map of one figure so that colours are comparable.
    """
    d = _as_map(depth, "depth").astype(np.float32)
    valid = _valid_depth(d)
    vmin, vmax = _range(d, valid, vmin, vmax)
    return _apply_lut(d, valid, vmin, vmax, cmap)


def colorize_error(pred, gt, vmax: float | None = None, cmap: str = "viridis") -> np.ndarray:
    """|pred - gt| on valid gt pixels -> (H, W, 3) uint8 RGB; no ground truth = black.

    The scale runs from 0 to ``vmax`` (default: the 99th percentile of the
    error, so a few outliers do not wash out the picture). The default colour
    map has no black, so "no ground truth" stays distinguishable from "no error".
    """
    p = _as_map(pred, "pred").astype(np.float32)
    g = _as_map(gt, "gt").astype(np.float32)
    if p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} differ in shape")
    valid = _valid_depth(g) & np.isfinite(p)
    err = np.abs(p - g)
    if vmax is None:
        vmax = float(np.percentile(err[valid], 99)) if valid.any() else 1.0
        vmax = vmax if vmax > 0 else 1.0
    return _apply_lut(err, valid, 0.0, float(vmax), cmap)


def colorize_planes(plane_index, num_planes: int, cmap: str = "jet", reverse: bool = True) -> np.ndarray:
    """Plane indices (H, W[, 1]) int in [0, num_planes) -> (H, W, 3) uint8 RGB.

    Each plane gets one flat colour, sampled evenly from ``cmap``. The paper
    shows plane classification "in reversed color scheme for better
    visibility": with ``reverse=True`` (default) the near planes get the colours
    the far depths have in :func:`colorize_depth` with the same map. For a
    qualitative look pass e.g. ``cmap="tab20", reverse=False``. Indices outside
    [0, num_planes) are drawn black.
    """
    if int(num_planes) < 1:
        raise ValueError(f"num_planes must be >= 1, got {num_planes}")
    num_planes = int(num_planes)
    p = _as_map(plane_index, "plane_index")
    if not (np.issubdtype(p.dtype, np.integer) or np.issubdtype(p.dtype, np.floating)):
        raise ValueError(f"plane_index must be numeric, got dtype {p.dtype}")
    p = np.where(np.isfinite(p), p, -1).astype(np.int64)
    valid = (p >= 0) & (p < num_planes)
    try:
        cm = matplotlib.colormaps[cmap]
    except KeyError as e:
        raise ValueError(f"unknown matplotlib colour map {cmap!r}") from e
    if getattr(cm, "N", 256) < 256:
        # Qualitative (listed) map: consecutive distinct colours (integer indexing),
        # repeating when there are more planes than colours.
        pos = np.arange(num_planes) % cm.N
    else:
        pos = np.linspace(0.0, 1.0, num_planes) if num_planes > 1 else np.array([0.5])
    if reverse:
        pos = pos[::-1]
    lut = np.round(np.asarray(cm(pos))[:, :3] * 255.0).astype(np.uint8)
    out = lut[np.clip(p, 0, num_planes - 1)]
    out[~valid] = 0
    return out


def colorize_confidence(confidence, cmap: str = "inferno") -> np.ndarray:
    """Confidence (H, W[, 1]) in [0, 1] -> (H, W, 3) uint8 RGB on a fixed 0..1 scale; NaN = black."""
    c = _as_map(confidence, "confidence").astype(np.float32)
    valid = np.isfinite(c)
    return _apply_lut(np.clip(c, 0.0, 1.0), valid, 0.0, 1.0, cmap)


def draw_sparse(
    rgb,
    sparse,
    radius: int = 2,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "jet",
    background: float = 0.4,
) -> np.ndarray:
    """Sparse points coloured by depth over a dimmed RGB image -> (H, W, 3) uint8.

    Points are dilated to (2 radius + 1)^2 squares for visibility; where dilated
    points overlap, the nearer one wins (the dilation runs on inverted depth).
    ``rgb`` may be None (black background); ``background`` scales its brightness.
    """
    s = _as_map(sparse, "sparse").astype(np.float32)
    valid = _valid_depth(s)
    vmin, vmax = _range(s, valid, vmin, vmax)
    if rgb is None:
        base = np.zeros(s.shape + (3,), np.uint8)
    else:
        base = _as_rgb_uint8(rgb)
        if base.shape[:2] != s.shape:
            raise ValueError(f"rgb {base.shape[:2]} and sparse {s.shape} differ in size")
        base = np.round(base.astype(np.float32) * float(background)).astype(np.uint8)
    if radius > 0 and valid.any():
        big = float(s[valid].max()) + 1.0
        inv = np.where(valid, big - s, 0.0).astype(np.float32)
        inv = cv2.dilate(inv, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
        mask = inv > 0
        s = np.where(mask, big - inv, 0.0).astype(np.float32)
    else:
        mask = valid
    col = _apply_lut(s, mask, vmin, vmax, cmap)
    out = base.copy()
    out[mask] = col[mask]
    return out


# ----------------------------------------------------------------------------- panels
def _label(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` at the top-left corner, white with a black outline."""
    img = np.ascontiguousarray(img.copy())
    h = img.shape[0]
    scale = max(0.35, min(1.0, h / 400.0))
    thick = 1 if scale < 0.7 else 2
    org = (4, 4 + int(round(18 * scale)))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return img


def panel_tiles(
    rgb,
    sparse,
    pred_depth,
    plane_index=None,
    confidence=None,
    gt=None,
    *,
    num_planes: int | None = None,
    planes=None,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "jet",
) -> list[tuple[str, np.ndarray]]:
    """The labelled tiles of :func:`prediction_panel`, in order, as (label, uint8 RGB) pairs.

    Always: "RGB", "sparse", "prediction". Then "planes" if ``plane_index`` is
    given, "confidence" if ``confidence`` is given, and "ground truth" and
    "|error|" (on valid ground truth only) if ``gt`` is given.

    Every depth-like tile (sparse, prediction, planes, ground truth) uses the one colour map
    ``cmap`` on the one range :func:`depth_range` (near and far get the same colours in all of them).
    The planes tile shows the depth of each pixel's plane when the plane depths ``planes`` ((D,) or
    (1, D), metres) are given, else the plane index on the same map (index 0 = the nearest plane).
    """
    img = _as_rgb_uint8(rgb)
    h, w = img.shape[:2]
    s = _as_map(sparse, "sparse").astype(np.float32)
    p = _as_map(pred_depth, "pred_depth").astype(np.float32)
    g = None if gt is None else _as_map(gt, "gt").astype(np.float32)
    for name, a in (("sparse", s), ("pred_depth", p), ("gt", g)):
        if a is not None and a.shape != (h, w):
            raise ValueError(f"{name} is {a.shape}, rgb is {(h, w)}")
    vmin, vmax = depth_range(s, p, g, vmin, vmax)
    tiles = [
        ("RGB", img),
        ("sparse", draw_sparse(img, s, vmin=vmin, vmax=vmax, cmap=cmap)),
        ("prediction", colorize_depth(p, vmin, vmax, cmap)),
    ]
    if plane_index is not None:
        tiles.append(("planes", _planes_tile(plane_index, (h, w), num_planes, planes, vmin, vmax, cmap)))
    if confidence is not None:
        c = _as_map(confidence, "confidence")
        if c.shape != (h, w):
            raise ValueError(f"confidence is {c.shape}, rgb is {(h, w)}")
        tiles.append(("confidence", colorize_confidence(c)))
    if g is not None:
        tiles.append(("ground truth", colorize_depth(g, vmin, vmax, cmap)))
        valid = _valid_depth(g)
        label = "|error|"
        if valid.any():
            rmse = float(np.sqrt(np.mean((p[valid] - g[valid]) ** 2)))
            label = f"|error| rmse {rmse:.3f} m"
        tiles.append((label, colorize_error(p, g, vmax=error_range(p, g))))
    return [(name, _label(t, name)) for name, t in tiles]


DEPTH_PERCENTILES = (2.0, 98.0)   # a panel's depth colours span these percentiles (one far corner does not count)


def depth_range(sparse, pred, gt=None, vmin: float | None = None, vmax: float | None = None,
                percentiles: tuple[float, float] = DEPTH_PERCENTILES) -> tuple[float, float]:
    """The one depth range (m) of a panel's depth tiles: the ``percentiles`` (2nd-98th) of the valid ground
    truth and the valid prediction together (the prediction alone without valid ground truth, the sparse
    points when neither has a valid pixel), so that a far corner or a few outliers do not stretch the colours
    over the whole scene (values beyond the range take its end colours); ``vmin`` / ``vmax`` override either end."""
    s = _as_map(sparse, "sparse").astype(np.float32)
    p = _as_map(pred, "pred").astype(np.float32)
    g = None if gt is None else _as_map(gt, "gt").astype(np.float32)
    ref = np.concatenate([a[_valid_depth(a)] for a in (p, g) if a is not None])
    if ref.size == 0:
        ref = s[_valid_depth(s)]
    lo, hi = (float(x) for x in np.percentile(ref, percentiles)) if ref.size else (0.0, 1.0)
    if hi <= lo and ref.size:
        lo, hi = float(ref.min()), float(ref.max())
    return float(lo if vmin is None else vmin), float(hi if vmax is None else vmax)


def depth_range_note(lo: float, hi: float, fixed: bool = False,
                     percentiles: tuple[float, float] = DEPTH_PERCENTILES) -> str:
    """What the depth colour bar says about its range: ``"2-98 %: 1.52-4.10"`` (``fixed``: ``"set: ..."``)."""
    how = "set" if fixed else f"{percentiles[0]:g}-{percentiles[1]:g} %"
    return f"{how}: {lo:.2f}-{hi:.2f}"


def error_range(pred, gt) -> float:
    """The top of the |error| colour scale (m): the 99th percentile of the error on valid ground truth (as
    :func:`colorize_error`'s default), 1 without any."""
    p = _as_map(pred, "pred").astype(np.float32)
    g = _as_map(gt, "gt").astype(np.float32)
    valid = _valid_depth(g) & np.isfinite(p)
    vmax = float(np.percentile(np.abs(p - g)[valid], 99)) if valid.any() else 1.0
    return vmax if vmax > 0 else 1.0


def _planes_tile(plane_index, hw, num_planes, planes, vmin: float, vmax: float, cmap: str) -> np.ndarray:
    """The planes tile: each pixel's plane depth on the panel's depth scale (``planes`` given), else its
    plane index on the same colour map, nearest plane first (never the reversed map)."""
    pi = _as_map(plane_index, "plane_index")
    if pi.shape != hw:
        raise ValueError(f"plane_index is {pi.shape}, rgb is {hw}")
    if planes is not None:
        depths = np.asarray(planes, np.float32).reshape(-1)
        idx = np.where(np.isfinite(pi), pi, -1).astype(np.int64)
        inside = (idx >= 0) & (idx < depths.size)
        d = np.where(inside, depths[np.clip(idx, 0, depths.size - 1)], 0.0)
        return colorize_depth(d, vmin, vmax, cmap)
    n = int(num_planes) if num_planes is not None else int(np.nanmax(pi)) + 1
    return colorize_planes(pi, max(n, 1), cmap=cmap, reverse=False)


def colour_bar(width: int, height: int, vmin: float, vmax: float, cmap: str, label: str,
               unit: str = "m", background: int = PANEL_BACKGROUND, note: str = "") -> np.ndarray:
    """A colour bar (height, width, 3) uint8 on ``background``: a line of text - ``vmin`` at the left,
    ``label [unit], note`` in the middle, ``vmax`` at the right - over a strip of ``cmap`` from ``vmin`` (left)
    to ``vmax`` (right). Text that does not fit the width is left out (the note first, then the middle)."""
    width, height = max(1, int(width)), max(2, int(height))
    bar = np.full((height, width, 3), background, np.uint8)
    strip = max(1, height // 3)
    lut = _lut(cmap)
    t = np.linspace(0.0, 1.0, width)
    bar[height - strip:] = lut[np.round(t * (len(lut) - 1)).astype(np.int64)][None]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, max(0.3, min(0.6, (height - strip - 3) / 22.0))
    name = f"{label} [{unit}]" if unit else label
    texts = [(f"{vmin:.3g}", "left"), (f"{vmax:.3g}", "right"), (f"{name}, {note}" if note else name, "centre")]
    sizes = [cv2.getTextSize(txt, font, scale, 1)[0] for txt, _ in texts]
    if note and sizes[0][0] + sizes[1][0] + sizes[2][0] + 16 > width:
        texts[2] = (name, "centre")
        sizes[2] = cv2.getTextSize(name, font, scale, 1)[0]
    if sizes[0][0] + sizes[1][0] + sizes[2][0] + 16 > width:
        texts, sizes = texts[:2], sizes[:2]
    if sizes[0][0] + sizes[1][0] + 8 > width:
        texts, sizes = [], []
    y = (height - strip + max([h for _, h in sizes], default=0)) // 2
    for (txt, where), (tw, _) in zip(texts, sizes):
        x = {"left": 2, "right": width - tw - 2, "centre": (width - tw) // 2}[where]
        cv2.putText(bar, txt, (x, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return bar


def tile_images(images: Sequence[np.ndarray], ncols: int, pad: int = 2, background: int = 0) -> np.ndarray:
    """Grid of equally sized (H, W, 3) uint8 images, row-major, ``pad`` pixels apart, on ``background``
    (the grey level of the padding and of the empty cells)."""
    if not images:
        raise ValueError("no images to tile")
    h, w = images[0].shape[:2]
    for im in images:
        if im.shape != (h, w, 3) or im.dtype != np.uint8:
            raise ValueError(f"tiles must all be ({h}, {w}, 3) uint8, got {im.shape} {im.dtype}")
    ncols = max(1, min(int(ncols), len(images)))
    nrows = math.ceil(len(images) / ncols)
    out = np.full((nrows * h + (nrows - 1) * pad, ncols * w + (ncols - 1) * pad, 3), background, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, ncols)
        out[r * (h + pad) : r * (h + pad) + h, c * (w + pad) : c * (w + pad) + w] = im
    return out


def prediction_panel(
    rgb,
    sparse,
    pred_depth,
    plane_index=None,
    confidence=None,
    gt=None,
    *,
    num_planes: int | None = None,
    planes=None,
    ncols: int | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "jet",
    pad: int = 2,
) -> np.ndarray:
    """One uint8 RGB picture of a prediction: labelled tiles on a grid, colour bars below.

    Tiles (see :func:`panel_tiles`): RGB, sparse points, predicted depth, then the
    plane-index map, the confidence map, the ground truth and the error map
    when given. All depth tiles share one colour map and one range (:func:`depth_range`: the 2nd-98th
    percentiles of the ground truth and the prediction), shown by the "depth" colour bar in metres, which
    says how it was set (``"depth [m], 2-98 %: 1.52-4.10"``; the error and confidence tiles get their own bars).
    ``ncols`` defaults to 1 for wide frames (W >= 2H, e.g. KITTI 1216x352) and 3
    otherwise; tiles are ``pad`` pixels apart on a grey background, so the grid is
    ``rows*H + (rows-1)*pad`` by ``ncols*W + (ncols-1)*pad``, and the bars add
    ``pad + bar height`` (:func:`panel_bar_height`) below it.

    Inputs are one frame: rgb (H, W, 3) uint8 or float in [0, 1]; the maps
    (H, W) or (H, W, 1); ``planes`` the frame's plane depths (D,) in metres.
    """
    tiles = panel_tiles(
        rgb, sparse, pred_depth, plane_index, confidence, gt,
        num_planes=num_planes, planes=planes, vmin=vmin, vmax=vmax, cmap=cmap,
    )
    h, w = tiles[0][1].shape[:2]
    if ncols is None:
        ncols = 1 if w >= 2 * h else 3
    grid = tile_images([t for _, t in tiles], ncols, pad, background=PANEL_BACKGROUND)
    lo, hi = depth_range(sparse, pred_depth, gt, vmin, vmax)
    bars = [("depth", lo, hi, cmap, "m", depth_range_note(lo, hi, fixed=vmin is not None and vmax is not None))]
    if gt is not None:
        bars.append(("|error|", 0.0, error_range(pred_depth, gt), "viridis", "m", ""))
    if confidence is not None:
        bars.append(("confidence", 0.0, 1.0, "inferno", "", ""))
    return np.concatenate([grid, _bar_row(bars, grid.shape[1], panel_bar_height(h), pad)], axis=0)


def panel_bar_height(tile_height: int) -> int:
    """Height of the colour bars under a panel of tiles ``tile_height`` high."""
    return int(max(15, min(30, round(tile_height / 7))))


def _bar_row(bars, width: int, height: int, pad: int) -> np.ndarray:
    """``pad`` grey rows, then the colour bars side by side across ``width``, ``pad`` grey pixels apart."""
    n = len(bars)
    bw = (width - (n - 1) * pad) // n
    row = np.full((pad + height, width, 3), PANEL_BACKGROUND, np.uint8)
    for k, (label, lo, hi, cmap, unit, note) in enumerate(bars):
        x0 = k * (bw + pad)
        row[pad:, x0:x0 + (bw if k < n - 1 else width - x0)] = colour_bar(
            bw if k < n - 1 else width - x0, height, lo, hi, cmap, label, unit, PANEL_BACKGROUND, note)
    return row


# ----------------------------------------------------------------------------- files
def _parent(path) -> pathlib.Path:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _write_png(p: pathlib.Path, a: np.ndarray, text: Mapping[str, str] | None) -> pathlib.Path:
    """``a`` as a PNG at ``p``; ``text`` entries become tEXt chunks right after the header
    (ancillary chunks: every PNG reader ignores them; :func:`png_text` reads them back)."""
    if not text:
        if not cv2.imwrite(str(p), a):
            raise OSError(f"could not write {p}")
        return p
    ok, buf = cv2.imencode(".png", a)
    if not ok:
        raise OSError(f"could not encode {p} as PNG")
    png = buf.tobytes()
    if png[12:16] != b"IHDR":          # 8-byte signature, then IHDR (4 length + 4 type + 13 data + 4 CRC)
        raise OSError(f"could not encode {p} as PNG (no IHDR chunk)")
    chunks = b"".join(_png_chunk(b"tEXt", k.encode("latin-1") + b"\0" + v.encode("latin-1"))
                      for k, v in text.items())
    p.write_bytes(png[:33] + chunks + png[33:])
    return p


def png_text(path) -> dict[str, str]:
    """The tEXt entries a PNG carries before its image data ({} for a file that is no readable PNG)."""
    out: dict[str, str] = {}
    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89PNG\r\n\x1a\n":
                return out
            while True:
                head = f.read(8)
                if len(head) < 8:
                    return out
                length, kind = struct.unpack(">I", head[:4])[0], head[4:]
                if kind in (b"IDAT", b"IEND") or length > 1 << 20:
                    return out
                data = f.read(length)
                f.read(4)                  # CRC
                if kind == b"tEXt" and b"\0" in data:
                    k, v = data.split(b"\0", 1)
                    out[k.decode("latin-1")] = v.decode("latin-1")
    except OSError:
        return out


def save_png(path, rgb_uint8, text: Mapping[str, str] | None = None) -> pathlib.Path:
    """Write an (H, W, 3) RGB or (H, W) grey uint8 image as PNG (RGB -> BGR for OpenCV);
    ``text``: optional tEXt entries (e.g. ``{"Software": "prjax predict"}``)."""
    a = np.asarray(rgb_uint8)
    if a.dtype != np.uint8:
        raise ValueError(f"save_png expects uint8, got {a.dtype}")
    if a.ndim == 3 and a.shape[-1] == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2BGR)
    elif not (a.ndim == 2 or (a.ndim == 3 and a.shape[-1] == 1)):
        raise ValueError(f"save_png expects (H, W, 3) or (H, W), got {a.shape}")
    return _write_png(_parent(path), a, text)


def save_depth_png16(path, depth_m, text: Mapping[str, str] | None = None) -> pathlib.Path:
    """Write depth in metres as a KITTI 16-bit PNG: uint16 = round(m x 256), 0 = invalid.

    Invalid pixels (<= 0, NaN, inf) are written as 0; values are clipped to
    65535 (255.996 m). Depths below 1/512 m round to 0 and so read back invalid.
    ``text``: optional tEXt entries, as in :func:`save_png`.
    """
    d = _as_map(depth_m, "depth_m").astype(np.float64)
    valid = _valid_depth(d)
    v = np.where(valid, np.round(np.where(valid, d, 0.0) * PNG16_SCALE), 0.0)
    v = np.clip(v, 0, 65535).astype(np.uint16)
    return _write_png(_parent(path), v, text)


# ----------------------------------------------------------------------------- curves
_AXES = ("step", "epoch")
_SKIP = {"step", "epoch", "time", "wall_time", "walltime", "timestamp", "elapsed", "split", "name"}
_VAL_SPLITS = {"val", "valid", "validation", "eval", "test"}
_VAL_PREFIXES = ("val/", "val_", "eval/", "eval_", "valid/", "validation/")


def _load_records(src) -> list[dict]:
    if isinstance(src, (str, os.PathLike)):
        p = pathlib.Path(src)
        if not p.is_file():
            raise FileNotFoundError(f"no JSON-lines file at {p}")
        recs = []
        with open(p) as f:
            for n, line in enumerate(f, 1):
                line = line.strip()
                if not line:
                    continue
                try:
                    recs.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise ValueError(f"{p}:{n}: not valid JSON: {e}") from e
        return [r for r in recs if isinstance(r, Mapping)]
    return [dict(r) for r in src]


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _is_val(rec: Mapping) -> bool:
    if str(rec.get("split", "")).lower() in _VAL_SPLITS:
        return True
    if "epoch" in rec and "step" not in rec:
        return True
    return any(str(k).startswith(_VAL_PREFIXES) for k in rec)


def plot_curves(
    jsonl_path_or_records: str | os.PathLike | Iterable[Mapping],
    out_png,
    keys: Sequence[str] | None = None,
    *,
    logy: bool = False,
    ncols: int = 3,
) -> pathlib.Path:
    """Line plots of training terms vs step and validation metrics vs epoch -> PNG.

    Input: a JSON-lines file (one record per line) or the records themselves, e.g.
    ``{"step": 100, "loss": 0.8, "depth_l1": 0.3, ...}``. A record counts as
    *validation* if ``record["split"]`` is one of val/valid/validation/eval/test,
    or it has "epoch" but no "step", or any key starts with "val/", "val_",
    "eval/", "eval_"; its values are plotted against "epoch" (or "step" when it
    has no epoch). Every other record is *training* and is plotted against "step".
    One subplot per (kind, key), training first.

    Args:
      keys: names to plot (matched against record keys, with or without a
        "val/"-style prefix); default every numeric key except step, epoch and
        time stamps. Non-numeric and non-finite values are skipped.
      logy: log-scale y axes (only where all plotted values are > 0).

    Returns the path written. Raises ValueError when nothing can be plotted.
    """
    records = _load_records(jsonl_path_or_records)
    wanted = None if keys is None else set(keys)

    def _want(k: str) -> bool:
        if k in _SKIP:
            return False
        if wanted is None:
            return True
        if k in wanted:
            return True
        for pre in _VAL_PREFIXES:
            if k.startswith(pre) and k[len(pre):] in wanted:
                return True
        return False

    series: dict[tuple[str, str], tuple[str, list, list]] = {}
    for rec in records:
        kind = "val" if _is_val(rec) else "train"
        xname = "epoch" if kind == "val" and "epoch" in rec else "step"
        x = rec.get(xname)
        if not _is_number(x):
            continue
        for k, v in rec.items():
            k = str(k)
            if not _want(k) or not _is_number(v) or not math.isfinite(float(v)):
                continue
            entry = series.setdefault((kind, k), (xname, [], []))
            entry[1].append(float(x))
            entry[2].append(float(v))
    if not series:
        raise ValueError(
            f"nothing to plot: no numeric {'values' if keys is None else sorted(keys)} "
            "with a numeric 'step' or 'epoch' in the records"
        )
    order = sorted(series, key=lambda kk: (kk[0] != "train", kk[1]))
    ncols = max(1, min(ncols, len(order)))
    nrows = math.ceil(len(order) / ncols)
    fig = figure(4.2 * ncols, 3.0 * nrows, dpi=100)
    for i, kk in enumerate(order):
        xname, xs, ys = series[kk]
        xs, ys = np.asarray(xs), np.asarray(ys)
        srt = np.argsort(xs, kind="stable")
        ax = fig.add_subplot(nrows, ncols, i + 1)
        ax.plot(xs[srt], ys[srt], marker="o" if len(xs) < 30 else None, ms=3, lw=1.2,
                color="tab:blue" if kk[0] == "train" else "tab:orange")
        ax.set_title(f"{kk[0]}: {kk[1]}", fontsize=10)
        ax.set_xlabel(xname)
        ax.grid(True, alpha=0.3)
        if logy and (ys > 0).all():
            ax.set_yscale("log")
    # fixed margins in inches instead of tight_layout, which renders the figure once more (half the time of
    # a plot, and training redraws both plots at every validation)
    w_in, h_in = fig.get_size_inches()
    fig.subplots_adjust(left=0.75 / w_in, right=1 - 0.2 / w_in, bottom=0.5 / h_in, top=1 - 0.35 / h_in,
                        wspace=0.3, hspace=0.5)
    p = _parent(out_png)
    fig.savefig(str(p), format="png")
    return p
