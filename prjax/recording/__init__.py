"""Recordings in: raw LiDAR point clouds, camera calibrations and ROS bags -> prjax's folder layout.

A LiDAR user has camera images, point clouds, a calibration (intrinsics, a lens model, the LiDAR-to-camera
transform) and often a ROS bag that holds all of it. This package turns them into the folder layout the rest
of prjax reads (``rgb/``, ``sparse/``, ``K.txt``, ``frames.txt``; :mod:`prjax.data.folder`):

- ``clouds.py``: point-cloud readers (KITTI ``.bin``, ``.pcd``, ``.ply``, ``.las``/``.laz``, ``.npy``/``.npz``)
- ``calib.py``: calibration readers (KITTI raw and object, ROS ``camera_info`` YAML, a rig file) -> Rig
- ``camera.py``: lens models, undistortion of the image to a pinhole camera
- ``projection.py``: points -> sparse depth map (z-buffer, the pixel convention, counted drops)
- ``occlusion.py``: the show-through filter (LiDAR points the camera cannot see)
- ``bag.py``: ROS 1 / ROS 2 bags (``rosbags``): images, point clouds, camera_info, /tf_static
- ``layout.py``: writing the output folder (atomic frames, ``frames.txt``)

The command is :mod:`prjax.tools.project` (``python -m prjax.project`` / ``prjax-project``).
"""
