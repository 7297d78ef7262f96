"""Tests for prjax.viz: colour maps, panels, 16-bit PNG round trip, curves."""
import json

import cv2
import numpy as np
import pytest

from prjax import viz
from prjax.data.io import read_depth_png
from prjax.errors import DataError

H, W = 24, 32


def _frame(seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.random((H, W, 3)).astype(np.float32)
    gt = rng.uniform(0.5, 10.0, (H, W, 1)).astype(np.float32)
    gt[:3] = 0  # no ground truth on the top rows
    sparse = np.zeros_like(gt)
    idx = rng.choice(H * W, 40, replace=False)
    sparse.flat[idx] = gt.flat[idx]
    pred = (gt + rng.normal(0, 0.1, gt.shape)).clip(0.5, None).astype(np.float32)
    planes = rng.integers(0, 16, (H, W, 1)).astype(np.int32)
    conf = rng.random((H, W, 1)).astype(np.float32)
    return rgb, sparse, pred, planes, conf, gt


def _is_img(a, shape=(H, W, 3)):
    return a.shape == shape and a.dtype == np.uint8


def test_colorize_depth():
    d = np.linspace(0, 5, H * W, dtype=np.float32).reshape(H, W)
    d[0, 0], d[0, 1] = np.nan, 0.0
    for x in (d, d[..., None]):
        c = viz.colorize_depth(x)
        assert _is_img(c)
    c = viz.colorize_depth(d, 1.0, 4.0)
    assert (c[0, 0] == 0).all() and (c[0, 1] == 0).all()  # NaN and 0 -> black
    assert (c.reshape(-1, 3)[2:].max(axis=1) > 0).all()  # valid pixels: jet has no black
    # Same vmin/vmax -> same colour for the same depth.
    a = viz.colorize_depth(np.full((2, 2), 3.0), 1.0, 4.0)
    b = viz.colorize_depth(np.array([[3.0, 1.0], [2.0, 4.0]]), 1.0, 4.0)
    assert (a[0, 0] == b[0, 0]).all() and not (b[0, 1] == b[0, 0]).all()
    with pytest.raises(ValueError):
        viz.colorize_depth(np.ones((2, 3, 4)))
    with pytest.raises(ValueError, match="colour map"):
        viz.colorize_depth(d, cmap="no_such_map")


def test_colorize_error_confidence_planes():
    rgb, sparse, pred, planes, conf, gt = _frame()
    e = viz.colorize_error(pred, gt)
    assert _is_img(e)
    assert (e[:3] == 0).all() and (e[3:].reshape(-1, 3).max(axis=1) > 0).all()
    with pytest.raises(ValueError, match="shape"):
        viz.colorize_error(pred[:10], gt)
    c = viz.colorize_confidence(conf)
    assert _is_img(c)
    p = viz.colorize_planes(planes, 16)
    assert _is_img(p)
    # One colour per plane, distinct planes distinct colours.
    colours = {tuple(p[y, x]) for y, x in zip(*np.nonzero(planes[..., 0] == 5))}
    assert len(colours) == 1
    lut = viz.colorize_planes(np.arange(16)[None], 16)[0]
    assert len({tuple(c) for c in lut}) == 16
    # Reversed scheme: plane 0 gets the colour of the far end of the depth map.
    far = viz.colorize_depth(np.array([[1.0, 2.0]]), 1.0, 2.0)[0, 1]
    assert (lut[0] == far).all()
    q = viz.colorize_planes(np.array([[0, 1, -1, 16]]), 16, cmap="tab20", reverse=False)
    assert (q[0, 2] == 0).all() and (q[0, 3] == 0).all() and not (q[0, 0] == q[0, 1]).all()


def test_draw_sparse():
    rgb, sparse, *_ = _frame()
    for r in (0, 1, 2):
        out = viz.draw_sparse(rgb, sparse, radius=r)
        assert _is_img(out)
    out0 = viz.draw_sparse(None, sparse, radius=0)
    assert ((out0.max(axis=-1) > 0) == (sparse[..., 0] > 0)).all()
    out2 = viz.draw_sparse(None, sparse, radius=2)
    assert (out2.max(axis=-1) > 0).sum() > (sparse > 0).sum()  # dilated
    with pytest.raises(ValueError, match="differ"):
        viz.draw_sparse(rgb[:10], sparse)


def test_prediction_panel_tiles():
    rgb, sparse, pred, planes, conf, gt = _frame()
    pad = 2
    bar = pad + viz.panel_bar_height(H)                    # the colour bars under the grid
    full = viz.prediction_panel(rgb, sparse, pred, planes, conf, gt, num_planes=16, ncols=3)
    assert full.dtype == np.uint8 and full.ndim == 3
    tiles = viz.panel_tiles(rgb, sparse, pred, planes, conf, gt, num_planes=16)
    assert [t[0] for t in tiles][:5] == ["RGB", "sparse", "prediction", "planes", "confidence"]
    assert len(tiles) == 7  # + ground truth + error
    assert full.shape == (3 * H + 2 * pad + bar, 3 * W + 2 * pad, 3)
    no_gt = viz.panel_tiles(rgb, sparse, pred, planes, conf)
    assert len(no_gt) == 5
    p = viz.prediction_panel(rgb, sparse, pred, planes, conf, ncols=5)
    assert p.shape == (H + bar, 5 * W + 4 * pad, 3)
    p = viz.prediction_panel((rgb * 255).astype(np.uint8), sparse, pred)
    assert p.shape == (H + bar, 3 * W + 2 * pad, 3)
    assert len(viz.panel_tiles(rgb, sparse, pred, gt=gt)) == 5
    # Wide frames (KITTI-like) stack vertically by default.
    wide = np.zeros((10, 40, 3), np.uint8)
    s = np.zeros((10, 40), np.float32)
    s[5, 5] = 3.0
    p = viz.prediction_panel(wide, s, np.full((10, 40), 3.0, np.float32), gt=s)
    assert p.shape == (5 * 10 + 4 * pad + pad + viz.panel_bar_height(10), 40, 3)
    with pytest.raises(ValueError):
        viz.prediction_panel(rgb, sparse[:5], pred)


def _tile(panel, k, ncols=3, pad=2):
    r, c = divmod(k, ncols)
    return panel[r * (H + pad):r * (H + pad) + H, c * (W + pad):c * (W + pad) + W]


def test_every_depth_tile_uses_one_colour_map_near_and_far_alike():
    """The issue-23 pictures: the planes tile coloured near and far the opposite way from the prediction and
    the ground truth. Now every depth-like tile maps one depth to one colour (jet, the panel's range)."""
    rgb, sparse, pred, _, conf, gt = _frame()
    plane_depths = np.linspace(1.0, 9.0, 16).astype(np.float32)
    index = np.abs(pred - plane_depths).argmin(-1)[..., None]         # each pixel's nearest plane
    tiles = dict(viz.panel_tiles(rgb, sparse, pred, index, conf, gt, num_planes=16, planes=plane_depths))
    vmin, vmax = viz.depth_range(sparse, pred, gt)
    want = viz.colorize_depth(plane_depths[index[..., 0]], vmin, vmax)
    rows = slice(12, None)                                           # below the label
    np.testing.assert_array_equal(tiles["planes"][rows], want[rows])
    same = viz.colorize_depth(pred, vmin, vmax)
    np.testing.assert_array_equal(tiles["prediction"][rows], same[rows])
    # without the plane depths: by index on the same map, the nearest plane at the near end
    t = dict(viz.panel_tiles(rgb, sparse, pred, index, conf, gt, num_planes=16))["planes"]
    near, far = viz.colorize_depth(np.array([[1.0, 2.0]]), 1.0, 2.0)[0]
    lut = viz.colorize_planes(np.arange(16)[None], 16, reverse=False)[0]
    assert (lut[0] == near).all() and (lut[-1] == far).all()
    ys, xs = np.nonzero(index[rows, :, 0] == 0)
    assert ys.size and (t[rows][ys, xs] == near).all()


def test_panel_has_a_depth_colour_bar_in_metres_and_a_grey_grid():
    rgb, sparse, pred, planes, conf, gt = _frame()
    panel = viz.prediction_panel(rgb, sparse, pred, planes, conf, gt, num_planes=16)
    grid_h = 3 * H + 2 * 2
    assert (panel[H:H + 2, :] == viz.PANEL_BACKGROUND).all()           # padding between rows
    assert (_tile(panel, 8) == viz.PANEL_BACKGROUND).all()              # the empty cell of the last row
    bars = panel[grid_h + 2:]
    strip = bars[-1]                                                    # the bottom row: the colour strips
    third = (panel.shape[1] - 4) // 3
    np.testing.assert_array_equal(strip[:third], viz.colour_bar(third, bars.shape[0], 0, 1, "jet", "depth")[-1])
    # the depth bar's ends are the panel's depth range, near on the left, with the same colours as the tiles
    vmin, vmax = viz.depth_range(sparse, pred, gt)
    ends = viz.colorize_depth(np.array([[vmin, vmax]]), vmin, vmax)[0]
    assert (strip[0] == ends[0]).all() and (strip[third - 1] == ends[1]).all()
    bar = viz.colour_bar(300, 30, 0.5, 9.87, "jet", "depth")
    text = bar[:20]
    assert (text == 255).all(axis=-1).any()                             # numbers written
    assert viz.colour_bar(8, 30, 0.5, 9.87, "jet", "depth")[:20].max() == viz.PANEL_BACKGROUND   # no room: no text


def _office(h=24, w=96, seed=1):
    """An office-like frame: desk, chairs and wall at 1.5-3 m, one far corner (a corridor) at 9.33 m."""
    rng = np.random.default_rng(seed)
    gt = rng.uniform(1.5, 3.0, (h, w, 1)).astype(np.float32)
    gt[:4, -10:] = 9.33                                                # the far corner: 1.7 % of the pixels
    gt[-2:, :4] = 0                                                    # no ground truth there
    pred = (gt + rng.normal(0, 0.02, gt.shape)).clip(1.46, None).astype(np.float32)
    sparse = np.where(rng.random(gt.shape) < 0.1, gt, 0).astype(np.float32)
    return rng.random((h, w, 3)).astype(np.float32), sparse, pred, gt


def test_a_far_corner_does_not_stretch_the_depth_colours_and_the_bar_says_the_range():
    rgb, sparse, pred, gt = _office()
    h, w = gt.shape[:2]
    lo, hi = viz.depth_range(sparse, pred, gt)
    both = np.concatenate([gt[gt > 0], pred.ravel()])
    np.testing.assert_allclose((lo, hi), np.percentile(both, [2, 98]), rtol=1e-6)
    assert 1.5 <= lo < 1.6 and 2.9 < hi < 3.05                         # the scene, not 1.46-9.33 m
    assert viz.depth_range(sparse, pred) == tuple(float(x) for x in np.percentile(pred, [2, 98]))  # no gt
    assert viz.depth_range(sparse, pred, gt, vmin=1.0, vmax=5.0) == (1.0, 5.0)
    plane_depths = np.linspace(1.0, 10.0, 8).astype(np.float32)
    index = np.abs(pred - plane_depths).argmin(-1)[..., None]
    tiles = dict(viz.panel_tiles(rgb, sparse, pred, index, None, gt, num_planes=8, planes=plane_depths))
    rows = slice(15, None)                                             # below the label
    for name, want in (("prediction", viz.colorize_depth(pred, lo, hi)),
                       ("ground truth", viz.colorize_depth(gt, lo, hi)),
                       ("planes", viz.colorize_depth(plane_depths[index[..., 0]], lo, hi)),
                       ("sparse", viz.draw_sparse(rgb, sparse, vmin=lo, vmax=hi))):
        np.testing.assert_array_equal(tiles[name][rows], want[rows], err_msg=name)   # one range for every tile
    far = viz.colorize_depth(np.array([[lo, hi]]), lo, hi)[0, 1]
    assert (tiles["prediction"][:4, -10:] == far).all()                  # the corner takes the far end's colour
    # the depth bar (the first of two under a 5-column grid) carries the range and how it was chosen
    panel = viz.prediction_panel(rgb, sparse, pred, gt=gt, ncols=5)
    bar_h, pad = viz.panel_bar_height(h), 2
    bw = (panel.shape[1] - pad) // 2
    note = viz.depth_range_note(lo, hi)
    assert note == f"2-98 %: {lo:.2f}-{hi:.2f}"
    bar = panel[-bar_h:, :bw]
    np.testing.assert_array_equal(bar, viz.colour_bar(bw, bar_h, lo, hi, "jet", "depth", "m", note=note))
    assert (bar != viz.colour_bar(bw, bar_h, lo, hi, "jet", "depth", "m")).any()      # the note is written
    fixed = viz.prediction_panel(rgb, sparse, pred, gt=gt, ncols=5, vmin=1.0, vmax=5.0)[-bar_h:, :bw]
    np.testing.assert_array_equal(fixed, viz.colour_bar(bw, bar_h, 1.0, 5.0, "jet", "depth", "m",
                                                        note="set: 1.00-5.00"))


def test_save_png(tmp_path):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    p = viz.save_png(tmp_path / "sub" / "a.png", rgb)
    back = cv2.imread(str(p), cv2.IMREAD_COLOR)
    assert back is not None and back.shape == (H, W, 3)
    assert (back[..., 2] == 200).all() and (back[..., :2] == 0).all()  # BGR on disk
    with pytest.raises(ValueError, match="uint8"):
        viz.save_png(tmp_path / "b.png", rgb.astype(np.float32))


def test_depth_png16_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(0.1, 90.0, (H, W)).astype(np.float32)
    d[0, :4] = [0.0, np.nan, -1.0, np.inf]
    d[1, 0] = 300.0  # beyond 65535 / 256 m
    p = viz.save_depth_png16(tmp_path / "d.png", d[..., None])
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (H, W)
    assert (raw[0, :4] == 0).all() and raw[1, 0] == 65535
    np.testing.assert_array_equal(raw[5, 5], np.round(d[5, 5] * 256).astype(np.uint16))
    back = read_depth_png(p)[..., None]  # the loaders' reader reads what viz writes
    assert back.shape == (H, W, 1) and back.dtype == np.float32
    ok = np.isfinite(d) & (d > 0) & (d < 255)
    assert np.abs(back[..., 0][ok] - d[ok]).max() <= 0.5 / 256 + 1e-6
    assert (back[..., 0][~(np.isfinite(d) & (d > 0))] == 0).all()
    with pytest.raises(DataError, match="not found"):
        read_depth_png(tmp_path / "missing.png")
    viz.save_png(tmp_path / "rgb.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(DataError, match="one channel|16-bit"):
        read_depth_png(tmp_path / "rgb.png")


def test_plot_curves(tmp_path):
    recs = [{"step": s, "loss": 1.0 / (s + 1), "ce": 0.5 / (s + 1), "lr": 1e-3} for s in range(0, 200, 10)]
    recs += [{"epoch": e, "split": "val", "rmse": 1.0 - 0.1 * e, "delta1": 0.5 + 0.05 * e} for e in range(4)]
    recs.append({"step": 5, "loss": float("nan"), "note": "text is skipped"})
    path = tmp_path / "log.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in recs) + "\n\n")
    out = viz.plot_curves(path, tmp_path / "plots" / "curves.png", keys=["loss", "ce", "rmse"])
    img = cv2.imread(str(out))
    assert img is not None and img.ndim == 3 and img.shape[0] > 50
    out2 = viz.plot_curves(recs, tmp_path / "all.png", logy=True)
    assert cv2.imread(str(out2)) is not None
    with pytest.raises(ValueError, match="nothing to plot"):
        viz.plot_curves(recs, tmp_path / "none.png", keys=["no_such_key"])
    with pytest.raises(FileNotFoundError):
        viz.plot_curves(tmp_path / "missing.jsonl", tmp_path / "x.png")
