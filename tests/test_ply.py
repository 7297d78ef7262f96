"""prjax/predict/ply.py and ``prjax.predict --ply``: the point cloud of a depth map, read back with plyfile
(a reader kept apart from prjax): points against the depth map and K, colours, the confidence property, the
--min_confidence filter, and --ply refused without K before any work."""
import json

import cv2
import numpy as np
import pytest

plyfile = pytest.importorskip("plyfile")

from conftest import call_main  # noqa: E402

from prjax import predict  # noqa: E402
from prjax.errors import DataError, UsageError  # noqa: E402
from prjax.tools import predict as predict_cli  # noqa: E402

K = np.array([[40.0, 0.0, 23.5], [0.0, 42.0, 15.5], [0.0, 0.0, 1.0]], np.float32)


def _read(path):
    ply = plyfile.PlyData.read(str(path))
    assert ply.text is False and ply.byte_order == "<"                    # binary little-endian
    return ply["vertex"].data


def _expected(depth, k, keep):
    v, u = np.nonzero(keep)
    z = depth[v, u].astype(np.float64)
    return np.stack([(u - k[0, 2]) * z / k[0, 0], (v - k[1, 2]) * z / k[1, 1], z], -1), v, u


def test_points_colours_and_confidence_read_back(tmp_path):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 6.0, (6, 8)).astype(np.float32)
    depth[0, 0], depth[1, 2] = 0.0, np.nan                               # no depth: no point
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    conf = rng.random((6, 8)).astype(np.float32)
    keep = conf >= 0.3                                                   # --min_confidence 0.3
    p = predict.write_ply(tmp_path / "f.ply", predict.depth_to_points(depth, K, rgb, conf, keep))
    assert not (tmp_path / "f.ply.tmp").exists()
    with pytest.raises(OSError):                                         # a failed write leaves no file
        predict.write_ply(tmp_path / "no_such_folder" / "f.ply", predict.depth_to_points(depth, K, rgb))
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(OSError):
        predict.write_ply(tmp_path / "d.ply", predict.depth_to_points(depth, K, rgb))
    assert not (tmp_path / "d.ply.tmp").exists()
    vert = _read(p)
    assert vert.dtype.names == ("x", "y", "z", "red", "green", "blue", "confidence")
    assert [vert.dtype[n] for n in ("x", "red", "confidence")] == [np.dtype("<f4"), np.dtype("u1"), np.dtype("<f4")]
    want = keep & np.isfinite(depth) & (depth > 0)
    xyz, v, u = _expected(depth, K, want)
    assert len(vert) == want.sum() < depth.size
    np.testing.assert_allclose(np.stack([vert["x"], vert["y"], vert["z"]], -1), xyz, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.stack([vert["red"], vert["green"], vert["blue"]], -1), rgb[v, u])
    np.testing.assert_array_equal(vert["confidence"], conf[v, u])
    assert (vert["confidence"] >= 0.3).all()
    # float RGB in [0, 1], no confidence (a network without one), no mask: every pixel with depth
    q = _read(predict.write_ply(tmp_path / "g.ply", predict.depth_to_points(depth, K, rgb / 255.0)))
    assert q.dtype.names == ("x", "y", "z", "red", "green", "blue") and len(q) == depth.size - 2
    np.testing.assert_array_equal(q["red"], rgb[..., 0][np.isfinite(depth) & (depth > 0)])


def test_ply_is_refused_without_intrinsics_before_any_work(tmp_path, capsys):
    rgb, sparse = tmp_path / "rgb.png", tmp_path / "sparse.png"             # none exist, nor the checkpoint
    code, _, err = call_main(predict_cli.main, ["--checkpoint", tmp_path / "no_run", "--rgb", rgb, "--sparse",
                                                sparse, "--out", tmp_path / "o", "--ply"], capsys)
    assert code == 2 and "--ply needs the camera intrinsics K: pass --intrinsics" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
    with pytest.raises(UsageError, match="--intrinsics is read for the point clouds of --ply only"):
        predict.check_ply(False, tmp_path / "K.txt")
    with pytest.raises(UsageError, match="drop --ply"):
        predict.check_ply(True, tmp_path / "K.txt", kitti_submission=True)


def test_intrinsics_from_a_file_or_one_file_per_frame(tmp_path):
    frames = [(tmp_path / "rgb" / f"{s}.png", tmp_path / "sparse" / f"{s}.png", None) for s in ("a", "b")]
    np.savetxt(tmp_path / "K.txt", K)
    assert all(np.array_equal(k, K) for k in predict.read_frame_intrinsics(tmp_path / "K.txt", frames))
    (tmp_path / "k").mkdir()
    np.savetxt(tmp_path / "k" / "a.txt", K)
    with pytest.raises(DataError, match=r"no b\.txt"):
        predict.read_frame_intrinsics(tmp_path / "k", frames)
    np.savetxt(tmp_path / "k" / "b.txt", 2 * K)
    with pytest.raises(DataError, match="fx, fy > 0"):
        predict.read_frame_intrinsics(tmp_path / "k", frames)         # 2K has a bottom row (0, 0, 2)
    k_b = K.copy()
    k_b[0, 0] = 80.0
    np.savetxt(tmp_path / "k" / "b.txt", k_b)
    ka, kb = predict.read_frame_intrinsics(tmp_path / "k", frames)
    assert np.array_equal(ka, K) and np.array_equal(kb, k_b)


@pytest.mark.slow(reason="predict's command on full-size frames")
def test_predict_writes_the_point_cloud_of_its_depth(tiny_workdir, tmp_path, capsys):
    """The 32x48 frame of the tiny checkpoint (compiled already by the predict and evaluate tests)."""
    from prjax.checkpoint import load_checkpoint
    from prjax.data.folder import load_frame
    from prjax.readout import inference_fn

    rng = np.random.default_rng(1)
    src = tmp_path / "in"
    src.mkdir()
    rgb = rng.integers(0, 256, (32, 48, 3), dtype=np.uint8)
    assert cv2.imwrite(str(src / "f0.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    sp = np.zeros((32, 48), np.float32)
    sp[::5, ::5] = rng.uniform(1.0, 4.0, sp[::5, ::5].shape)
    np.save(src / "f0_sparse.npy", sp)
    np.savetxt(src / "K.txt", K)
    ck = load_checkpoint(tiny_workdir)
    s = load_frame(src / "f0.png", src / "f0_sparse.npy")
    conf = np.asarray(inference_fn(ck.config.model)(ck.variables, s["rgb"][None], s["sparse"][None])
                      ["confidence"][0, ..., 0])
    c = float(np.median(conf))
    out = tmp_path / "o"
    code, _, err = call_main(predict_cli.main, ["--checkpoint", tiny_workdir, "--rgb", src / "f0.png", "--sparse",
                                                src / "f0_sparse.npy", "--out", out, "--ply", "--intrinsics",
                                                src / "K.txt", "--min_confidence", c, "--no_panels", "--quiet"],
                             capsys)
    assert code == 0, err
    depth = np.load(out / "f0.npy")
    keep = conf >= c
    vert = _read(out / "f0.ply")
    xyz, v, u = _expected(depth, K, keep)
    assert 0 < len(vert) == keep.sum() < keep.size                      # under --min_confidence: left out
    np.testing.assert_allclose(np.stack([vert["x"], vert["y"], vert["z"]], -1), xyz, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.stack([vert["red"], vert["green"], vert["blue"]], -1), rgb[v, u])
    np.testing.assert_allclose(vert["confidence"], conf[v, u], atol=1e-6)
    rec = json.loads((out / "predictions.json").read_text())
    assert rec["intrinsics"] == str(src / "K.txt") and rec["frames"][0]["ply_points"] == len(vert)
    assert "f0.ply" in rec["files"]


def test_an_empty_or_misshapen_intrinsics_file_is_one_clear_line(tmp_path, capsys):
    """Issue 53, item 12: an empty --intrinsics file printed numpy's UserWarning before the error; a 3x3 K with an
    extra row was read as a 3x4 projection (the error showed a matrix not in the file). Each is one line saying
    what the file holds; K on 3 lines, on one line, one number a line, and a 3x4 projection are read as K."""
    import warnings

    from prjax.data.io import read_intrinsics_txt
    frames = [(tmp_path / "rgb" / "a.png", tmp_path / "sparse" / "a.png", None)]
    f = tmp_path / "K.txt"
    f.write_text("")
    with warnings.catch_warnings():
        warnings.simplefilter("error")                      # no warning on the way to the error
        with pytest.raises(DataError, match=r"^intrinsics file is empty: .*K\.txt \(need the 9 numbers of K"):
            predict.read_frame_intrinsics(f, frames)
    np.savetxt(f, np.vstack([K, [[7.0, 8.0, 9.0]]]))
    with pytest.raises(DataError, match=r"must hold K as 3 rows of 3 numbers .*got 4 row\(s\) of 3: "):
        predict.read_frame_intrinsics(f, frames)
    for layout in (K, K.reshape(1, 9), K.reshape(9, 1), np.hstack([K, [[1.0], [2.0], [3.0]]]),
                   np.hstack([K, np.zeros((3, 1))]).reshape(1, 12)):
        np.savetxt(f, layout)
        np.testing.assert_array_equal(read_intrinsics_txt(f), K.astype(np.float32))
