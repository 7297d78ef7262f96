"""``prjax.project``'s workflow: the frames of a recording (folders or a ROS bag) -> the folder layout.

:func:`folder_sources` pairs images and clouds by file stem (a calibration file for all frames, or a folder of
per-frame files matched by stem, as KITTI object's ``calib/NNNNNN.txt``); :func:`bag_sources` takes the pairs of
a ROS bag (:mod:`prjax.recording.bag`). :func:`project_frame` reads, undistorts and projects one frame, with the
optional show-through filter; :func:`run_project` writes them all (:mod:`prjax.recording.layout`), stopping
cleanly between frames on SIGINT / SIGTERM.
"""
from __future__ import annotations

import pathlib
import time
from dataclasses import dataclass, replace
from typing import Callable, Iterable

import cv2
import numpy as np

from prjax.data.io import IMAGE_EXTS
from prjax.errors import DataError, Interrupted, StopSignals, UsageError
from prjax.recording import calib as calib_lib
from prjax.recording.camera import Undistorter, pinhole_K
from prjax.recording.clouds import CLOUD_EXTS, read_cloud
from prjax.recording.layout import Writer, check_out, frame_line
from prjax.recording.occlusion import OcclusionFilter, remove_show_through
from prjax.recording.projection import count_in_image, project

CALIB_EXTS = (".txt", ".yaml", ".yml", ".json")


@dataclass(frozen=True)
class Settings:
    depth_scale: float = 256.0
    min_depth: float = 0.1
    bin_fields: int = 4
    alpha: float | None = None
    occlusion: OcclusionFilter | None = None
    camera: str = "02"


@dataclass
class Source:
    """One frame to project: its name, how to read its image (RGB uint8) and cloud (N, 3), its rig."""
    name: str
    image_label: str
    cloud_label: str
    read_image: Callable[[], np.ndarray]
    read_xyz: Callable[[], np.ndarray]
    rig: calib_lib.Rig
    dt: float | None = None


def read_image(path: pathlib.Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"image {path} cannot be read (missing, corrupt or not an image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _by_stem(folder: pathlib.Path, exts, what: str, flag: str) -> dict[str, pathlib.Path]:
    if not folder.is_dir():
        raise DataError(f"{flag} {folder} is not a folder")
    files: dict[str, pathlib.Path] = {}
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in exts and not p.name.startswith("."):
            if p.stem in files:
                raise DataError(f"{flag} {folder}: two {what} files for frame '{p.stem}' ({files[p.stem].name}, "
                                f"{p.name}); keep one")
            files[p.stem] = p
    if not files:
        raise DataError(f"{flag} {folder} holds no {what} file ({', '.join(exts)})")
    return files


def _rigs(calib: pathlib.Path, stems: list[str], cam: str) -> dict[str, calib_lib.Rig]:
    """One rig for all (a file, or a KITTI raw folder) or one per frame (a folder of <stem>.<ext>)."""
    if calib.is_dir() and not all((calib / f).is_file() for f in calib_lib.KITTI_RAW_FILES):
        files = _by_stem(calib, CALIB_EXTS, "calibration", "--calib")
        missing = [s for s in stems if s not in files]
        if missing:
            raise DataError(f"--calib {calib}: no calibration file for frame '{missing[0]}' ({len(missing)} of "
                            f"{len(stems)} frames have none)")
        return {s: calib_lib.read_calibration(files[s], cam) for s in stems}
    rig = calib_lib.read_calibration(calib, cam)
    return dict.fromkeys(stems, rig)


def _with_transforms(rigs: dict, T_path, invert: bool, stems_for_T: list[str]) -> dict:
    if T_path is None:
        for s, r in rigs.items():
            calib_lib.require_transform(r, r.source)
        return rigs
    Ts = calib_lib.read_transforms(T_path, stems_for_T, invert)
    return {s: replace(r, T_cam_lidar=Ts[s]) for s, r in rigs.items()}


def folder_sources(images, clouds, calib, T_cam_lidar=None, invert_T: bool = False,
                   settings: Settings = Settings()) -> tuple[list[Source], dict]:
    """The frames of an image folder and a cloud folder, paired by stem; (sources, {unpaired counts})."""
    imgs = _by_stem(pathlib.Path(images), IMAGE_EXTS, "image", "--images")
    clds = _by_stem(pathlib.Path(clouds), CLOUD_EXTS, "point-cloud", "--clouds")
    stems = [s for s in imgs if s in clds]
    if not stems:
        raise DataError(f"no frame pairs: the stems of --images ({', '.join(list(imgs)[:3])} ...) and --clouds "
                        f"({', '.join(list(clds)[:3])} ...) never match; frames are paired by file stem")
    rigs = _with_transforms(_rigs(pathlib.Path(calib), stems, settings.camera), T_cam_lidar, invert_T, sorted(clds))
    sources = [Source(s, str(imgs[s]), str(clds[s]), (lambda p=imgs[s]: read_image(p)),
                      (lambda p=clds[s]: read_cloud(p, settings.bin_fields)), rigs[s]) for s in stems]
    return sources, {"images_without_cloud": len(imgs) - len(stems), "clouds_without_image": len(clds) - len(stems)}


def bag_sources(bag, image_topic=None, cloud_topic=None, camera_info_topic=None, max_dt: float = 0.05,
                calib=None, T_cam_lidar=None, invert_T: bool = False,
                settings: Settings = Settings()) -> tuple[Iterable[Source], int, dict]:
    """The paired frames of a ROS bag: (sources, how many, {unpaired counts}); the camera from the bag's
    CameraInfo unless ``calib`` is given, the transform from /tf_static unless ``T_cam_lidar`` is."""
    from prjax.recording.bag import read_bag
    rec = read_bag(bag, image_topic=image_topic, cloud_topic=cloud_topic, camera_info_topic=camera_info_topic,
                   max_dt=max_dt)
    if calib is not None:
        rig = calib_lib.read_calibration(calib, settings.camera)
    elif rec.camera_info is not None:
        ci = rec.camera_info
        cam = calib_lib.check_camera(calib_lib.Camera(K=ci["K"], model=ci["distortion_model"], D=ci["D"],
                                                      width=ci["width"], height=ci["height"]),
                                     f"{bag} ({rec.camera_info_topic})")
        rig = calib_lib.Rig(cam, None, f"{bag} ({rec.camera_info_topic})")
    else:
        raise UsageError(f"{bag} has no sensor_msgs/CameraInfo topic: pass --calib FILE")
    if T_cam_lidar is not None:
        rig = replace(rig, T_cam_lidar=calib_lib.read_transforms(T_cam_lidar, ["all"], invert_T)["all"])
    elif rig.T_cam_lidar is None and rec.T_cam_lidar is not None:
        rig = replace(rig, T_cam_lidar=calib_lib.check_rigid(rec.T_cam_lidar, f"{bag} (/tf_static)"))
    if rig.T_cam_lidar is None:
        raise UsageError(f"{bag}: /tf_static has no chain from '{rec.cloud_frame}' to '{rec.image_frame}': pass "
                         f"--T_cam_lidar FILE (16 numbers, p_cam = T p_lidar)")
    if not rec.pairs:
        raise DataError(f"{bag}: no image of {rec.image_topic} has a cloud of {rec.cloud_topic} within --max_dt "
                        f"{max_dt} s ({len(rec.unpaired)} images); raise --max_dt or check the clocks")

    def stream():
        for fr in rec.frames():
            p = fr.pair
            yield Source(p.name, f"{rec.image_topic}@{p.t_image:.6f}", f"{rec.cloud_topic}@{p.t_cloud:.6f}",
                         (lambda im=fr.image: im), (lambda xyz=fr.xyz: xyz), rig, p.dt)
    return stream(), len(rec.pairs), {"images_without_cloud": len(rec.unpaired)}


class _Cameras:
    """The pinhole K and the undistortion tables per (camera, image size), computed once."""

    def __init__(self, alpha):
        self.alpha, self.cache = alpha, {}

    def get(self, camera: calib_lib.Camera, width: int, height: int):
        key = (camera.K.tobytes(), camera.D.tobytes(), camera.model, width, height)
        if key not in self.cache:
            K_new = pinhole_K(camera, width, height, self.alpha)
            self.cache[key] = (K_new, Undistorter(camera, width, height, K_new))
        return self.cache[key]


def _no_point_message(src: Source, xyz, K, h, w, min_depth) -> str:
    inv = count_in_image(xyz, np.linalg.inv(src.rig.T_cam_lidar), K, h, w, min_depth)
    hint = (f"with the inverse transform {inv} points would: the transform is probably camera-to-LiDAR; "
            f"pass --invert_T (or its inverse)" if inv else "nor would the inverse transform: check the "
            f"calibration and the cloud's unit (metres)")
    return f"frame {src.name}: the cloud {src.cloud_label} puts no point in front of the camera inside the image; {hint}"


def project_frame(src: Source, settings: Settings, cameras: _Cameras):
    """(rgb, projection, the map to write, K of the written pinhole, points removed as show-through) of one
    frame; the projection is the unfiltered z-buffer (its counts are those of frames.txt), the map to write is
    its encoding with the show-through filter applied when it is on."""
    rgb = src.read_image()
    h, w = rgb.shape[:2]
    cam = src.rig.camera
    if cam.width is not None and (cam.width, cam.height) != (w, h):
        raise DataError(f"frame {src.name}: the image {src.image_label} is {w}x{h} but the calibration "
                        f"({src.rig.source}) is for {cam.width}x{cam.height}: the wrong calibration or camera?")
    K_new, undistort = cameras.get(cam, w, h)
    xyz = src.read_xyz()
    if len(xyz) == 0:
        raise DataError(f"frame {src.name}: the cloud {src.cloud_label} is empty")
    proj = project(xyz, src.rig.T_cam_lidar, K_new, h, w, depth_scale=settings.depth_scale,
                   min_depth=settings.min_depth)
    if proj.counts["pixels"] == 0:
        raise DataError(_no_point_message(src, xyz, K_new, h, w, settings.min_depth))
    encoded, removed = proj.encoded, 0
    if settings.occlusion is not None:
        encoded, removed = remove_show_through(proj.encoded, settings.occlusion)
    return undistort(rgb), proj, encoded, K_new, removed


def run_project(sources: Iterable[Source], out, settings: Settings, *, inputs=(), overwrite: bool = False,
                total: int | None = None, log=print) -> dict:
    """Project and write every frame; returns a summary (frames, points, seconds per frame)."""
    out = pathlib.Path(out)
    check_out(out, [pathlib.Path(p) for p in inputs if p is not None], overwrite)
    writer = Writer(out, overwrite)
    cameras = _Cameras(settings.alpha)
    n, secs, pixels, removed_total = 0, 0.0, [], 0
    with StopSignals() as stop:
        for src in sources:
            t0 = time.perf_counter()
            rgb, proj, encoded, K, removed = project_frame(src, settings, cameras)
            writer.write(src.name, rgb, encoded, K,
                         frame_line(src.name, src.image_label, src.cloud_label, proj.counts, removed, src.dt))
            secs += time.perf_counter() - t0
            n += 1
            pixels.append(proj.counts["pixels"] - removed)
            removed_total += removed
            if log and (n == 1 or n % 50 == 0 or n == total):
                log(f"frame {n}{'' if total is None else f'/{total}'} {src.name}: {pixels[-1]} points in the image")
            if stop.signum is not None:
                writer.finish()
                raise Interrupted(f"stopped by signal {stop.signum} after {n} frames; {out} holds them "
                                  f"(frames.txt lists them)", 128 + stop.signum)
    writer.finish()
    return {"frames": n, "seconds_per_frame": secs / max(n, 1), "median_points": float(np.median(pixels)) if pixels else 0,
            "show_through_removed": removed_total}


ACCUMULATE_COLUMNS = ("name", "window", "window_points", "moving_removed", "show_through_removed", "own_pixels",
                      "pixels")


class _SweepCache:
    """The clouds of the current window, read once each (frames are processed in order)."""

    def __init__(self, files: dict, bin_fields: int):
        self.files, self.bin_fields, self.data = files, bin_fields, {}

    def get(self, stem: str) -> np.ndarray:
        if stem not in self.data:
            self.data[stem] = read_cloud(self.files[stem], self.bin_fields)
        return self.data[stem]

    def keep(self, stems) -> None:
        self.data = {s: v for s, v in self.data.items() if s in set(stems)}


def _cloud_transforms(sources: list[Source], stems: list[str], T_cam_lidar, invert_T: bool) -> dict:
    """Every cloud's T_cam_lidar (window members need one too, with or without an image)."""
    if T_cam_lidar is not None:
        return calib_lib.read_transforms(T_cam_lidar, stems, invert_T)
    Ts = {s.name: s.rig.T_cam_lidar for s in sources}
    if len({T.tobytes() for T in Ts.values()}) > 1 and set(Ts) != set(stems):
        raise UsageError("per-frame calibrations and clouds without images: pass --T_cam_lidar with one line per "
                         "cloud so that every sweep of a window has its transform")
    return {s: Ts.get(s, next(iter(Ts.values()))) for s in stems}


def run_accumulate(images, clouds, calib, out, settings: Settings, acc, *, T_cam_lidar=None, invert_T=False,
                   poses=None, pose_format="matrix", pose_frame="lidar", timestamps=None, imu_to_velo=None,
                   overwrite=False, log=print) -> dict:
    """``prjax.accumulate``: every frame with an image gets rgb/ and sparse/ (its own sweep, as prjax.project
    writes them) and gt/, the accumulated target of its window's sweeps (:mod:`prjax.recording.accumulate`)."""
    from prjax.recording.accumulate import accumulate_maps, sweep_map, window_indices
    from prjax.recording.poses import lidar_to_world
    sources, unpaired = folder_sources(images, clouds, calib, T_cam_lidar, invert_T, settings)
    files = _by_stem(pathlib.Path(clouds), CLOUD_EXTS, "point-cloud", "--clouds")
    stems = sorted(files)
    Tc = _cloud_transforms(sources, stems, T_cam_lidar, invert_T)
    L = lidar_to_world(stems, poses, pose_format, pose_frame, Tc, timestamps, imu_to_velo)
    out = pathlib.Path(out)
    check_out(out, [pathlib.Path(images), pathlib.Path(clouds)], overwrite)
    writer = Writer(out, overwrite)
    (out / "accumulate.txt").write_text("# prjax.accumulate (tab-separated): " + "\t".join(ACCUMULATE_COLUMNS) + "\n")
    cache, cameras = _SweepCache(files, settings.bin_fields), _Cameras(settings.alpha)
    n, dens = 0, []
    with StopSignals() as stop:
        for src in sources:
            i = stems.index(src.name)
            win = [stems[j] for j in window_indices(i, len(stems), acc.window)]
            cache.keep(win)
            src.read_xyz = (lambda s=src.name: cache.get(s))
            rgb, proj, encoded, K, removed = project_frame(src, settings, cameras)
            h, w = rgb.shape[:2]
            to_cam = Tc[src.name] @ np.linalg.inv(L[src.name])
            maps = [proj.depth.astype(np.float32) if s == src.name else      # the own sweep: projected already
                    sweep_map(cache.get(s), to_cam @ L[s], K, h, w, depth_scale=settings.depth_scale,
                              min_depth=settings.min_depth) for s in win]
            a = accumulate_maps(maps, win.index(src.name), acc, settings.depth_scale)
            gt_line = "\t".join([src.name, f"{win[0]}-{win[-1]}"] + [str(a.counts[k]) for k in ACCUMULATE_COLUMNS[2:]])
            writer.write(src.name, rgb, encoded, K, frame_line(src.name, src.image_label, src.cloud_label,
                                                              proj.counts, removed, None), a.encoded, gt_line)
            n += 1
            dens.append(a.counts["pixels"] / max(a.counts["own_pixels"], 1))
            if log and (n == 1 or n % 20 == 0 or n == len(sources)):
                log(f"frame {n}/{len(sources)} {src.name}: target {a.counts['pixels']} pixels from {len(win)} sweeps "
                    f"({dens[-1]:.1f}x its own sweep)")
            if stop.signum is not None:
                writer.finish()
                raise Interrupted(f"stopped by signal {stop.signum} after {n} frames; {out} holds them", 128 + stop.signum)
    writer.finish()
    return {"frames": n, "density_x": float(np.median(dens)) if dens else 0.0, **unpaired}
