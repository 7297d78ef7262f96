"""Dense depth for your own frames with a trained PR-Net.

    python -m prjax.predict --checkpoint runs/nyu --rgb frame.png --sparse frame_sparse.png --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb image/ --sparse velodyne_raw/ --gt groundtruth_depth/ \\
        --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb test/image --sparse test/velodyne_raw \\
        --out submission/ --kitti_submission

Inputs: ``--rgb`` and ``--sparse`` (and optional ``--gt``) are single files or folders. In
folders, frames are matched by file stem (KITTI's ``..._image_...`` / ``..._velodyne_raw_...``
/ ``..._groundtruth_depth_...`` names are matched too). Depth files are 16-bit PNGs with
metres = value / ``--depth_scale`` (default 256, the KITTI convention; 1000 for millimetre
PNGs) or ``.npy`` arrays in metres; 0 = no measurement. Any image size works (the network
pads internally); the network is compiled once per distinct frame size.

Outputs in ``--out``, per frame (named by the RGB file's stem):

* ``<stem>.png``       dense depth, 16-bit PNG, value = round(metres x 256) (KITTI convention);
* ``<stem>.npy``       dense depth, float32 (H, W) metres;
* ``<stem>_panel.png`` RGB, sparse points, predicted depth, plane-index map, confidence map,
                       and ground truth + error map when ``--gt`` is given;
* ``predictions.json`` per-frame sizes, seconds and (with ``--gt``) RMSE / MAE.

``--kitti_submission`` writes only what the KITTI depth-completion benchmark expects: one
16-bit PNG per input, named like the **sparse** input file (``velodyne_raw``), directly
in ``--out`` (zip the folder's contents to submit).

Bad input (missing file, RGB and sparse of different sizes, an all-zero sparse map, a
checkpoint that does not fit its config) prints a message and exits with status 2.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Sequence

import numpy as np

from prjax import enable_compilation_cache
from prjax.evaluate import (PRJaxError, checkpoint_and_config, inference_fn, run_cli,
                            split_config_overrides)

__all__ = ["match_frames", "predict_frames", "main"]

DEPTH_EXTS = (".png", ".npy")
_WARM: dict[int, set] = {}   # frame sizes each cached inference function has been compiled for


def _image_exts():
    from prjax.data.io import IMAGE_EXTS  # noqa: PLC0415
    return IMAGE_EXTS


def _key(stem: str) -> str:
    """Stem with the KITTI folder infix removed, so image / velodyne_raw / groundtruth names match."""
    for tag in ("_groundtruth_depth_", "_velodyne_raw_", "_image_"):
        if tag in stem:
            return stem.replace(tag, "_", 1)
    return stem


def _list(folder: pathlib.Path, exts) -> list[pathlib.Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in exts)


def match_frames(rgb, sparse, gt=None) -> list[tuple[pathlib.Path, pathlib.Path, pathlib.Path | None]]:
    """(rgb, sparse, gt or None) path triples from files or folders (matched by stem)."""
    rgb, sparse = pathlib.Path(rgb), pathlib.Path(sparse)
    gt = None if gt is None else pathlib.Path(gt)
    for what, p in (("--rgb", rgb), ("--sparse", sparse), ("--gt", gt)):
        if p is not None and not p.exists():
            raise PRJaxError(f"{what}: file or folder not found: {p}")
    if rgb.is_file():
        if not sparse.is_file():
            raise PRJaxError(f"--rgb is a file, so --sparse must be a file too (got folder {sparse})")
        if gt is not None and not gt.is_file():
            raise PRJaxError(f"--rgb is a file, so --gt must be a file too (got folder {gt})")
        return [(rgb, sparse, gt)]
    if not sparse.is_dir():
        raise PRJaxError(f"--rgb is a folder, so --sparse must be a folder too (got file {sparse})")
    if gt is not None and not gt.is_dir():
        raise PRJaxError(f"--rgb is a folder, so --gt must be a folder too (got file {gt})")
    images = _list(rgb, _image_exts())
    if not images:
        raise PRJaxError(f"no images ({'/'.join(_image_exts())}) in {rgb}")

    def index(folder):
        files = _list(folder, DEPTH_EXTS)
        by = {}
        for f in files:
            by.setdefault(f.stem, f)
            by.setdefault(_key(f.stem), f)
        return by

    sp_index = index(sparse)
    gt_index = index(gt) if gt is not None else None
    frames, missing = [], []
    for img in images:
        sp = sp_index.get(img.stem) or sp_index.get(_key(img.stem))
        if sp is None:
            missing.append(f"no sparse depth for {img.name} in {sparse} (expected {img.stem}.png or .npy)")
            continue
        g = None
        if gt_index is not None:
            g = gt_index.get(img.stem) or gt_index.get(_key(img.stem))
            if g is None:
                missing.append(f"no ground truth for {img.name} in {gt}")
                continue
        frames.append((img, sp, g))
    if missing:
        more = f" (and {len(missing) - 3} more)" if len(missing) > 3 else ""
        raise PRJaxError("; ".join(missing[:3]) + more)
    return frames


def load_user_frame(rgb_path, sparse_path, gt_path=None, depth_scale: float = 256.0) -> dict:
    """One Sample (prjax.data conventions) with clear errors for size mismatches and empty sparse maps."""
    from prjax.data.folder import load_frame  # noqa: PLC0415

    if not depth_scale > 0:
        raise PRJaxError(f"--depth_scale must be > 0, got {depth_scale}")
    s = load_frame(rgb_path, sparse_path, gt_path, depth_scale=depth_scale)
    if not (s["sparse"] > 0).any():
        raise PRJaxError(f"the sparse depth map {sparse_path} has no valid (> 0) point: nothing to complete "
                         "(wrong file, or wrong --depth_scale?)")
    return s


def predict_frames(ck, frames, out_dir, *, depth_scale: float = 256.0, kitti_submission: bool = False,
                   panels: bool = True, verbose: bool = True) -> list[dict]:
    """Run the network of ``ck`` (a :class:`prjax.evaluate.Checkpoint`) on path triples, write the outputs.

    Every frame is read and checked before the first prediction, so a bad frame stops the
    run before anything is written. Returns one record per frame (also in predictions.json).
    """
    import jax  # noqa: PLC0415
    from prjax import viz  # noqa: PLC0415

    say = print if verbose else (lambda *a, **k: None)
    out = pathlib.Path(out_dir)
    samples = [load_user_frame(r, s, g, depth_scale) for r, s, g in frames]
    names = [(s_path.stem if kitti_submission else r.stem) for (r, s_path, _), _s in zip(frames, samples)]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise PRJaxError(f"several input frames share the output name(s) {dup[:3]}; rename them")
    out.mkdir(parents=True, exist_ok=True)
    fn = inference_fn(ck.config.model)
    is_pr = ck.name == "prnet"
    seen = _WARM.setdefault(id(fn), set())
    records = []
    for (rgb_path, sp_path, gt_path), s, name in zip(frames, samples, names):
        rgb = jax.numpy.asarray(s["rgb"][None])
        sparse = jax.numpy.asarray(s["sparse"][None])
        shape = tuple(s["rgb"].shape[:2])
        first = shape not in seen
        if first:
            t0 = time.perf_counter()
            jax.block_until_ready(fn(ck.variables, rgb, sparse))
            say(f"compiled for {shape[1]}x{shape[0]} (WxH) in {time.perf_counter() - t0:.1f} s")
            seen.add(shape)
        t0 = time.perf_counter()
        res = jax.block_until_ready(fn(ck.variables, rgb, sparse))
        dt = time.perf_counter() - t0
        depth = np.asarray(res["depth"][0, ..., 0], np.float32)
        if not np.isfinite(depth).all():
            raise PRJaxError(f"the network produced non-finite depth for {rgb_path} (a broken checkpoint?)")
        rec = {"name": name, "rgb": str(rgb_path), "sparse": str(sp_path), "height": shape[0], "width": shape[1],
               "seconds": dt, "sparse_points": int((s["sparse"] > 0).sum()),
               "depth_min": float(depth.min()), "depth_max": float(depth.max())}
        if depth.max() > 65535 / 256.0:
            say(f"warning: {name}: depth up to {depth.max():.1f} m is clipped to 255.996 m in the 16-bit PNG")
        if (nonpos := int((depth <= 0).sum())):
            rec["nonpositive_pixels"] = nonpos
            say(f"warning: {name}: {nonpos} pixel(s) have predicted depth <= 0 (down to {depth.min():.2f} m: "
                "the network reads out below its nearest plane - is the input far outside its training range?); "
                "they are 0 (= invalid) in the 16-bit PNG")
        viz.save_depth_png16(out / f"{name}.png", depth)
        if not kitti_submission:
            np.save(out / f"{name}.npy", depth)
            gt = s["gt"][..., 0] if gt_path is not None else None
            if gt is not None:
                valid = gt > 0
                if valid.any():
                    err = depth[valid] - gt[valid]
                    rec["rmse"] = float(np.sqrt(np.mean(err ** 2)))
                    rec["mae"] = float(np.mean(np.abs(err)))
                rec["gt"] = str(gt_path)
            if panels:
                panel = viz.prediction_panel(
                    s["rgb"], s["sparse"], depth,
                    plane_index=np.asarray(res["plane_index"][0]) if is_pr else None,
                    confidence=np.asarray(res["confidence"][0]) if is_pr else None,
                    gt=gt, num_planes=int(ck.config.model.num_planes) if is_pr else None)
                viz.save_png(out / f"{name}_panel.png", panel)
        records.append(rec)
        msg = f"{name}: {shape[1]}x{shape[0]}, {rec['sparse_points']} sparse points, {dt * 1e3:.0f} ms"
        if "rmse" in rec:
            msg += f", RMSE {rec['rmse']:.3f} m, MAE {rec['mae']:.3f} m"
        say(msg)
    if not kitti_submission:
        (out / "predictions.json").write_text(json.dumps(
            {"checkpoint": str(ck.path), "step": ck.step, "depth_png_scale": 256.0, "frames": records}, indent=2))
    say(f"wrote {len(records)} frame(s) to {out}")
    return records


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m prjax.predict",
        description="Dense depth for your own RGB + sparse depth frames (16-bit PNG / .npy).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="training work directory or checkpoint step dir")
    p.add_argument("--which", default="best", choices=("best", "latest"))
    p.add_argument("--config", help="config file; default: the config.json saved by training")
    p.add_argument("--rgb", required=True, help="an image file or a folder of images")
    p.add_argument("--sparse", required=True, help="a sparse depth file (16-bit PNG or .npy) or a folder")
    p.add_argument("--gt", help="optional ground truth (file or folder) for error maps and RMSE")
    p.add_argument("--depth_scale", type=float, default=256.0, help="16-bit PNG value per metre (inputs)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--kitti_submission", action="store_true",
                   help="only 16-bit PNGs named like the sparse inputs (KITTI benchmark layout)")
    p.add_argument("--no_panels", action="store_true", help="skip the colourised panels")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--traceback", action="store_true", help="show the Python trace on errors")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)

    def body():
        rest, overrides = split_config_overrides(argv)
        args = build_parser().parse_args(rest)
        frames = match_frames(args.rgb, args.sparse, args.gt)
        enable_compilation_cache()
        ck = checkpoint_and_config(args.checkpoint, args.config, overrides, args.which)
        predict_frames(ck, frames, args.out, depth_scale=args.depth_scale, kitti_submission=args.kitti_submission,
                       panels=not args.no_panels, verbose=not args.quiet)
        return 0

    return run_cli(body, "--traceback" in argv)


if __name__ == "__main__":
    sys.exit(main())
