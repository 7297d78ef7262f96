"""The synthetic street world made like real LiDAR frames: cameras and LiDARs of real rigs, and scans that
have what projected real scans have and a depth render lacks (``data.street_cameras``; pretrained/RESEARCH.md,
"Outdoor").

* **Cameras** (:data:`CAMERAS`): KITTI's colour camera (1242x375, fx 721.5) and PandaSet's front camera at
  the half resolution of ``../shared/realdata/pandaset`` (960x540, fx 985). A training sample is a window of
  ``(height, width)`` pixels of such a full frame, at a new random place every epoch (a camera whose
  principal point is shifted: only the window is ray cast); a validation sample is the bottom-centre window.
* **LiDARs** (:data:`LIDARS`): KITTI's Velodyne HDL-64E (+2 to -24.9 deg, 0.17 deg azimuth steps, 8 cm above
  and 27 cm behind the camera) and PandaSet's Hesai Pandar64 (+15 to -25 deg, 48 of its 64 beams 1/6 deg
  apart between +2 and -6 deg, 0.2 deg steps, on the roof: 10-50 cm above and 0-80 cm behind the camera).
* **The scan** (:func:`scan`): every (beam, azimuth step) that can reach the window is a ray cast from the
  LiDAR's own origin into the scene, and its hit projected into the camera with a z-buffer over the scan
  points only, as real scans are projected (KITTI's ``velodyne_raw``, PandaSet's ``sparse/``). So points
  that the LiDAR sees and the camera does not (the background beside a near edge, seen from another
  place) show through in front of near objects. Returns are missing where real ones are: no sky, few
  from glass (a car's cabin) and dark paint (the share of returns follows the paint's brightness),
  fewer at grazing angles on the road and far away (beyond 40 m, down to 60 % at 80 m); a 2 cm range noise.
  Depths beyond 80 m are neither measured nor ground truth. :func:`lidar_points` gives the returns in 3-D
  (camera and world coordinates, with the primitive each hit; :mod:`prjax.data.drive` casts whole drives).
* **Streets**: the outdoor scene of :mod:`prjax.data.synthetic` (road, pavements, grass, facades, cars,
  poles, trees) plus rows of parked cars along the kerbs (:func:`parked_rows`).

The ground truth is the camera's own depth render (every pixel, to 80 m), so a network learns to trust the
points that agree with the image and to drop the ones that show through.

Determinism: the scene of ``index`` is that of :func:`prjax.data.synthetic.render_frame` (seed, split,
index); the parked rows, the window and the scan have streams of their own (seeded by (seed, split,
index) and (seed, index, epoch)), so a resumed run draws the same samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prjax.data import sensor as sensor_lib
from prjax.data import synthetic
from prjax.data.io import make_sample
from prjax.data.sparse import eval_rng, hdl64e_elevations

OUTDOOR_MAX = synthetic.OUTDOOR_MAX
PANDASET_K = np.array([[985.007, 0.0, 484.750], [0.0, 985.005, 241.399], [0.0, 0.0, 1.0]], np.float32)


def pandar64_elevations() -> np.ndarray:
    """Beam elevations (degrees, descending) of a Hesai Pandar64: 6 coarse beams above +2 deg, 48 beams 1/6 deg
    apart from +1.83 to -6 deg, 10 coarse beams down to -25 deg (the vendor's layout, rounded)."""
    top = np.array([15.0, 11.0, 8.0, 5.0, 3.0, 2.0])
    fine = 1.8333 - np.arange(48) * (7.8333 / 47)
    bottom = np.array([-7.0, -8.0, -9.0, -10.0, -11.0, -12.0, -13.0, -14.0, -19.0, -25.0])
    return np.concatenate([top, fine, bottom])


@dataclass(frozen=True)
class Lidar:
    """A spinning LiDAR: beam elevations (deg), azimuth step (deg) and its mount relative to the camera
    (camera coordinates, x right, y down, z forward, metres): each of x, y, z uniform in its (lo, hi)."""
    elevations: tuple
    azimuth_step: float
    mount: tuple


@dataclass(frozen=True)
class Camera:
    size: tuple            # full frame (H, W)
    K: np.ndarray          # its intrinsics
    lidar: str             # the LiDAR of the rig (a key of LIDARS)


LIDARS = {
    "hdl64e": Lidar(tuple(hdl64e_elevations(64, 2.0, -24.9)), 0.17, ((-0.02, 0.02), (-0.10, -0.06), (-0.29, -0.25))),
    "pandar64": Lidar(tuple(pandar64_elevations()), 0.2, ((-0.1, 0.1), (-0.5, -0.1), (-0.8, 0.0))),
}
CAMERAS = {
    "kitti": Camera((375, 1242), synthetic.KITTI_K, "hdl64e"),
    "pandaset": Camera((540, 960), PANDASET_K, "pandar64"),
}


def parked_rows(scene: dict, rng: np.random.Generator) -> None:
    """Add rows of parked cars along the kerbs of ``scene`` (each side with probability 0.6), in place."""
    ground = scene["prims"][0]
    noise = rng.random((32, 32)).astype(np.float32)
    for side in (-1, 1):
        if rng.random() >= 0.6:
            continue
        z = rng.uniform(2.0, 12.0)
        end = rng.uniform(25.0, 75.0)
        while z < end:
            x = ground.road_x + side * (ground.road_w / 2 - rng.uniform(0.9, 1.2))
            scene["prims"] += synthetic.car(rng, noise, x, z)
            z += rng.uniform(4.6, 8.0) if rng.random() < 0.85 else rng.uniform(8.0, 20.0)


def window(camera: str, height: int, width: int, rng: np.random.Generator | None) -> tuple[int, int]:
    """(y0, x0) of a (height, width) window of the camera's frame: random with ``rng``, else bottom-centre."""
    H, W = CAMERAS[camera].size
    if height > H or width > W:
        raise ValueError(f"a {width}x{height} window does not fit the {camera} frame ({W}x{H})")
    if rng is None:
        return H - height, (W - width) // 2
    return int(rng.integers(0, H - height + 1)), int(rng.integers(0, W - width + 1))


def street_frame(seed: int, index: int, split: str, camera: str, height: int, width: int,
                 window_rng: np.random.Generator | None):
    """(rgb (h, w, 3), depth (h, w) m, K, scene) of the window of street ``index`` seen by ``camera``."""
    y0, x0 = window(camera, height, width, window_rng)
    K = CAMERAS[camera].K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    scene, rng = street_scene(seed, index, split)
    rgb, depth = synthetic.render(scene, K, height, width, rng)
    return rgb, depth, K, scene


def street_scene(seed: int, index: int, split: str) -> tuple[dict, np.random.Generator]:
    """(scene, its generator, drawn up to the render) of street ``index``: the outdoor scene and its parked rows."""
    split_id = synthetic.SPLITS[split]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), split_id, int(index)]))
    scene = synthetic.make_scene("outdoor", rng)
    parked_rows(scene, np.random.default_rng(np.random.SeedSequence([int(seed), split_id, int(index), 7])))
    return scene, rng


def _ray_grid(K, h, w, lidar: Lidar, mount, rng):
    """Unit ray directions (N, 3) in camera axes of the (beam, azimuth) cells that can reach the window."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u = np.array([0, w / 2, w, 0, w, 0, w / 2, w], np.float64)
    v = np.array([0, 0, 0, h / 2, h / 2, h, h, h], np.float64)
    az, el = [], []
    for z in (1.5, 5.0, OUTDOOR_MAX):
        p = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, np.full_like(u, z)], 1) - mount
        az.append(np.degrees(np.arctan2(p[:, 0], p[:, 2])))
        el.append(np.degrees(np.arctan2(-p[:, 1], np.hypot(p[:, 0], p[:, 2]))))
    az, el = np.concatenate(az), np.concatenate(el)
    beams = np.asarray(lidar.elevations) + rng.uniform(-0.02, 0.02, len(lidar.elevations))
    beams = beams[(beams >= el.min() - 0.2) & (beams <= el.max() + 0.2)]
    step = lidar.azimuth_step
    azs = np.arange(az.min() - 0.5 + rng.uniform(0, step), az.max() + 0.5, step)
    e, a = np.radians(np.repeat(beams, azs.size)), np.radians(np.tile(azs, beams.size))
    return np.stack([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)], 1).astype(np.float32)


def _returns(scene, origin, D, rng):
    """(range (N,), returned (N,) bool, primitive hit (N,), -1 = none) of the rays ``D`` (world, unit) cast from
    ``origin``."""
    t_best = np.full(len(D), np.inf, np.float32)
    id_best = np.full(len(D), -1, np.int32)
    for k, prim in enumerate(scene["prims"]):
        t = prim.intersect(origin, D)
        better = t < t_best
        t_best[better], id_best[better] = t[better], k
    hit = np.isfinite(t_best) & (t_best < OUTDOOR_MAX)
    share = np.array([getattr(p, "lidar_return", 1.0) for p in scene["prims"]] + [0.0], np.float32)[id_best]
    share = share * np.clip(1.0 - 0.4 * (t_best - 40.0) / 40.0, 0.6, 1.0)         # fewer far away
    ground = np.isin(id_best, [k for k, p in enumerate(scene["prims"]) if isinstance(p, synthetic.Ground)])
    share[ground] *= np.clip(10.0 * np.abs(D[ground, 1]), 0.3, 1.0)              # grazing angles on the road
    noisy = t_best + np.float32(0.02) * rng.standard_normal(len(D), dtype=np.float32)
    return noisy, hit & (rng.random(len(D)) < share), id_best


@dataclass(frozen=True)
class LidarPoints:
    """The returns of one sweep: in the camera's coordinates (x right, y down, z forward) and the world's, and the
    index of the scene primitive each one hit."""
    camera: np.ndarray     # (N, 3) float32
    world: np.ndarray      # (N, 3) float32
    prim: np.ndarray       # (N,) int32


def lidar_points(scene: dict, K: np.ndarray, height: int, width: int, lidar: Lidar, mount: np.ndarray,
                 rng: np.random.Generator) -> LidarPoints:
    """The returns of ``lidar`` mounted at ``mount`` (camera coordinates, m) from the rays that can reach the
    (height, width) window of ``K``, cast from the LiDAR's own origin into ``scene``."""
    dirs = _ray_grid(np.asarray(K, np.float64), height, width, lidar, mount, rng)
    R = scene["R"]                                   # camera -> world (the LiDAR's axes are the camera's)
    origin = (scene["origin"] + R @ mount).astype(np.float32)
    D = dirs @ R.T.astype(np.float32)
    rng_m, ok, prim = _returns(scene, origin, D, rng)
    camera = dirs[ok] * rng_m[ok, None] + mount.astype(np.float32)
    return LidarPoints(camera, origin + D[ok] * rng_m[ok, None], prim[ok])


def scan(scene: dict, K: np.ndarray, height: int, width: int, camera: str, rng: np.random.Generator,
         lidar: Lidar | None = None) -> np.ndarray:
    """The sparse depth (height, width) float32 m (0 = no point) of the rig's LiDAR (or ``lidar``) projected
    into the window."""
    lidar = lidar or LIDARS[CAMERAS[camera].lidar]
    mount = np.array([rng.uniform(lo, hi) for lo, hi in lidar.mount])
    p = lidar_points(scene, K, height, width, lidar, mount, rng).camera
    z = p[:, 2]
    front = z > 0.5
    p, z = p[front], z[front]
    u = np.round(K[0, 0] * p[:, 0] / z + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * p[:, 1] / z + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    pix, z = v[inside] * width + u[inside], z[inside]
    out = np.zeros(height * width, np.float32)
    order = np.lexsort((z, pix))                     # per pixel the nearest point, as a projected scan keeps
    first = np.ones(order.size, bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    out[pix[order][first]] = z[order][first]
    return out.reshape(height, width)


class StreetDataset:
    """Street windows with rig scans (module docstring); the dataset protocol (len, get(index, epoch)).

    Sample ``index`` is seen by camera ``cameras[index % len(cameras)]``; training samples get a new window,
    scan draw and (``appearance``) camera effects every epoch, and (``rgb_dropout``) a blank image with that
    probability; validation samples are fixed (bottom-centre windows, :func:`prjax.data.sparse.eval_rng`)."""

    def __init__(self, size: int, height: int, width: int, seed: int = 0, split: str = "train",
                 cameras=("kitti", "pandaset"), appearance: bool = False, rgb_dropout: float = 0.0):
        bad = [c for c in cameras if c not in CAMERAS]
        if bad or not cameras:
            raise ValueError(f"street cameras must be a non-empty subset of {tuple(CAMERAS)}, got {tuple(cameras)}")
        if split not in synthetic.SPLITS:
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        if size <= 0:
            raise ValueError(f"size must be positive, got {size}")
        for c in cameras:
            window(c, height, width, None)           # the window fits every camera
        self.size, self.height, self.width, self.seed = int(size), int(height), int(width), int(seed)
        self.split, self.cameras = split, tuple(cameras)
        self.appearance, self.rgb_dropout = bool(appearance), float(rgb_dropout)

    def __len__(self) -> int:
        return self.size

    def get(self, index: int, epoch: int = 0) -> dict:
        if not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for {self.size} samples")
        camera = self.cameras[index % len(self.cameras)]
        train = self.split == "train"
        if train:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 6, int(index), int(epoch)]))
        else:
            rng = eval_rng(index, self.seed)
        rgb, depth, K, scene = street_frame(self.seed, index, self.split, camera, self.height, self.width,
                                            rng if train else None)
        sparse = scan(scene, K, self.height, self.width, camera, rng)
        if train and self.appearance:
            rgb = sensor_lib.photometric(rgb, rng)
        if train and self.rgb_dropout and rng.random() < self.rgb_dropout:
            rgb = np.full_like(rgb, rng.uniform(0.1, 0.9))
        return make_sample(rgb, sparse, depth, K, f"street/{camera}/{self.split}/{self.seed}/{index}")

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
