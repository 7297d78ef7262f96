"""A LiDAR + camera recording -> prjax's folder layout (``python -m prjax.project`` / ``prjax-project``).

    python -m prjax.project --images image_2/ --clouds velodyne/ --calib calib/ --out frames/       # KITTI object
    python -m prjax.project --images 2011_09_26_drive_0001_sync/image_02/data \\
        --clouds 2011_09_26_drive_0001_sync/velodyne_points/data --calib 2011_09_26/ --out frames/  # KITTI raw
    python -m prjax.project --images images/ --clouds pcd/ --calib camera_info.yaml --T_cam_lidar T.txt \\
        --out frames/                                                                              # fisheye rig
    python -m prjax.project --bag drive.bag --out frames/          # ROS 1 / ROS 2 bag: topics found by type

Then ``python -m prjax.predict --checkpoint outdoor --rgb frames/rgb --sparse frames/sparse --out pred/``.
Formats, conventions and the show-through filter: :mod:`prjax.recording` and docs/lidar.md.
"""
from __future__ import annotations

import sys
from typing import Sequence

from prjax import cli
from prjax.errors import UsageError
from prjax.recording.occlusion import OcclusionFilter
from prjax.recording.run import Settings, bag_sources, folder_sources, run_project


def add_folder_arguments(p) -> None:
    """The inputs of a recording in folders (prjax.project and prjax.accumulate)."""
    p.add_argument("--images", type=cli.path, help="folder of camera images (paired with --clouds by file stem)")
    p.add_argument("--clouds", type=cli.path,
                   help="folder of point clouds: .bin (KITTI), .pcd, .ply, .las/.laz, .npy/.npz")
    p.add_argument("--calib", type=cli.path,
                   help="calibration: a KITTI raw date folder (calib_cam_to_cam.txt + calib_velo_to_cam.txt), a KITTI "
                        "object calib .txt, a ROS camera_info YAML, a rig YAML/JSON; or a folder of per-frame files "
                        "named like the clouds")
    p.add_argument("--T_cam_lidar", type=cli.path,
                   help="LiDAR-to-camera transform: 16 numbers row by row (p_cam = T p_lidar), one line of 16 per "
                        "cloud file (sorted by stem), or a folder of <stem>.txt; replaces the calibration's")
    p.add_argument("--invert_T", action="store_true",
                   help="--T_cam_lidar holds the other direction (p_lidar = T p_cam, e.g. camera-to-world poses of "
                        "clouds stored in the world frame): use its inverse")
    p.add_argument("--camera", default="02", choices=("02", "03", "2", "3"),
                   help="KITTI calibrations: the colour camera (02 left, 03 right)")


def add_output_arguments(p) -> None:
    """The output folder and the projection's settings (prjax.project and prjax.accumulate)."""
    p.add_argument("--out", type=cli.path, required=True, help="output folder (new or empty)")
    p.add_argument("--depth_scale", type=float, default=256.0,
                   help="16-bit PNG value per metre of sparse/ (256 as KITTI; 1000 for millimetres)")
    p.add_argument("--min_depth", type=float, default=0.1,
                   help="drop points nearer than this (camera z, metres)")
    p.add_argument("--bin_fields", type=int, default=4, help=".bin clouds: float32 values per point (KITTI 4, "
                                                              "nuScenes 5)")
    p.add_argument("--alpha", type=float, default=None,
                   help="distorted cameras: the pinhole's scale, 0 (only valid pixels) to 1 (every raw pixel); "
                        "default: the calibration's K")
    p.add_argument("--occlusion_filter", default="off", metavar="off|on|ALONG,ACROSS,MARGIN",
                   help="remove show-through points of sparse/ (LiDAR points hidden from the camera behind nearer "
                        f"ones); on = {OcclusionFilter().along},{OcclusionFilter().across},{OcclusionFilter().margin} "
                        "(prjax.recording.occlusion)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier output of this command in --out")
    p.add_argument("--quiet", action="store_true")


def build_parser():
    p = cli.parser("python -m prjax.project", "Images + LiDAR point clouds + calibration (or a ROS bag) -> "
                   "the folder layout prjax trains, evaluates and predicts on (rgb/, sparse/, K.txt, frames.txt).")
    add_folder_arguments(p)
    p.add_argument("--bag", type=cli.path, help="a ROS 1 .bag, or a ROS 2 bag folder / .db3 / .mcap (rosbags)")
    p.add_argument("--image_topic", help="--bag: the sensor_msgs/Image or CompressedImage topic (found by type "
                                         "when the bag has one)")
    p.add_argument("--cloud_topic", help="--bag: the sensor_msgs/PointCloud2 topic")
    p.add_argument("--camera_info_topic", help="--bag: the sensor_msgs/CameraInfo topic (or --calib)")
    p.add_argument("--max_dt", type=float, default=0.05,
                   help="--bag: pair each image with the cloud nearest in time within this many seconds")
    add_output_arguments(p)
    return p


def occlusion_setting(text: str) -> OcclusionFilter | None:
    if text == "off":
        return None
    if text == "on":
        return OcclusionFilter()
    try:
        along, across, margin = text.split(",")
        return OcclusionFilter(int(along), int(across), float(margin))
    except ValueError:
        raise UsageError(f"--occlusion_filter {text!r}: off, on, or ALONG,ACROSS,MARGIN (e.g. 12,2,0.2)") from None


def settings_from(args) -> Settings:
    if not args.depth_scale > 0:
        raise UsageError(f"--depth_scale {args.depth_scale}: must be > 0 (256 for KITTI PNGs, 1000 for mm)")
    if not args.min_depth > 0:
        raise UsageError(f"--min_depth {args.min_depth}: must be > 0 metres")
    if getattr(args, "max_dt", 1.0) <= 0:
        raise UsageError(f"--max_dt {args.max_dt}: must be > 0 seconds")
    return Settings(depth_scale=args.depth_scale, min_depth=args.min_depth, bin_fields=args.bin_fields,
                    alpha=args.alpha, occlusion=occlusion_setting(args.occlusion_filter), camera=args.camera)


def folder_inputs(args) -> None:
    missing = [f for f, v in (("--images", args.images), ("--clouds", args.clouds), ("--calib", args.calib))
               if v is None]
    if missing:
        raise UsageError(f"{', '.join(missing)} missing: give --images, --clouds and --calib"
                         + (" (or --bag)" if hasattr(args, "bag") else ""))


def _main(args, overrides) -> int:
    if overrides:
        raise UsageError(f"prjax.project takes no --config overrides ({overrides[0]})")
    settings = settings_from(args)
    if args.bag is not None:
        if args.images or args.clouds:
            raise UsageError("--bag reads images and clouds from the bag: leave out --images / --clouds")
        sources, total, unpaired = bag_sources(args.bag, args.image_topic, args.cloud_topic, args.camera_info_topic,
                                               args.max_dt, args.calib, args.T_cam_lidar, args.invert_T, settings)
        inputs = [args.bag]
    else:
        folder_inputs(args)
        sources, unpaired = folder_sources(args.images, args.clouds, args.calib, args.T_cam_lidar, args.invert_T,
                                           settings)
        total, inputs = len(sources), [args.images, args.clouds]
    log = None if args.quiet else print
    for what, n in unpaired.items():
        if n:
            print(f"note: {n} {what.replace('_', ' ')} (not written; frames.txt lists the written ones)")
    s = run_project(sources, args.out, settings, inputs=inputs, overwrite=args.overwrite, total=total, log=log)
    if not args.quiet:
        print(f"wrote {s['frames']} frames to {args.out} ({s['median_points']:.0f} points per frame (median), "
              f"{s['seconds_per_frame'] * 1000:.0f} ms per frame"
              + (f", {s['show_through_removed']} show-through points removed" if settings.occlusion else "") + ")")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(_main, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
