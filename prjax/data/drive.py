"""A drive through the synthetic street world: one scene, the rig moving along the road, some cars moving.

Frame ``t`` (an offset from the drive's reference frame 0, at ``t * dt`` seconds) sees the scene with the camera
(and its rigidly mounted LiDAR) moved by ``ego_velocity * t * dt`` and every :class:`Mover`'s primitives moved
by its velocity times the same time; everything else stays. Only boxes move (a car is a body box and a cabin
box, :func:`prjax.data.synthetic.car`). The truth of a frame is the camera's depth render of
:meth:`Drive.scene_at`; its sweep is :func:`sweep`, the rays of a spinning LiDAR over +-80 deg of azimuth (not only
those that reach the camera's window, so that sweeps taken from other places cover the window too), each point
with the primitive it hit, so a test knows which points are on moving cars.

:func:`street_drive` makes the drive of street ``index`` (:func:`prjax.data.street.street_scene`): the ego lane
(2.2 m either side of the camera's path) and the lanes of the moving cars are cleared of the scene's cars, and
moving cars are added: one ahead in the ego lane (6-14 m/s, the same way) and two oncoming in the left half of
the road (8-15 m/s). Used by pretrained/experiments/accumulate_street.py (issue 50: accumulated targets checked
where the truth is known).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from prjax.data import street, synthetic

SPIN_HALF_ANGLE = 80.0        # degrees of azimuth either side of the camera's axis that a sweep casts
CLEAR = 2.2                   # metres either side of a moving car's (or the camera's) path kept free of cars


@dataclass(frozen=True)
class Mover:
    prims: tuple                  # indices into the scene's prims (boxes)
    velocity: tuple               # world m/s (x right, y up, z along the road)


@dataclass
class Drive:
    scene: dict                   # the scene at frame 0
    movers: list = field(default_factory=list)
    ego_velocity: tuple = (0.0, 0.0, 10.0)
    dt: float = 0.1

    def moving_prims(self) -> np.ndarray:
        return np.array(sorted(k for m in self.movers for k in m.prims), np.int64)

    def camera_to_world(self, t: int) -> np.ndarray:
        """4x4 camera-to-world pose of frame ``t``."""
        T = np.eye(4)
        T[:3, :3] = self.scene["R"]
        T[:3, 3] = np.asarray(self.scene["origin"], np.float64) + np.asarray(self.ego_velocity) * t * self.dt
        return T

    def scene_at(self, t: int) -> dict:
        """The scene as frame ``t`` sees it (camera and movers moved; the other primitives shared)."""
        prims = list(self.scene["prims"])
        for m in self.movers:
            shift = (np.asarray(m.velocity) * t * self.dt).astype(np.float32)
            for k in m.prims:
                if not isinstance(prims[k], synthetic.Box):
                    raise TypeError(f"only boxes move in a drive, prim {k} is a {type(prims[k]).__name__}")
                moved = copy.copy(prims[k])
                moved.c = prims[k].c + shift
                prims[k] = moved
        origin = self.camera_to_world(t)[:3, 3].astype(np.float32)
        return dict(self.scene, prims=prims, origin=origin)


def spin_window(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Intrinsics of a (height, width) window with ``K``'s rows but +-:data:`SPIN_HALF_ANGLE` deg across, for
    :func:`prjax.data.street.lidar_points`' ray grid."""
    W = np.array(K, np.float64)
    W[0, 0] = (width / 2) / np.tan(np.radians(SPIN_HALF_ANGLE))
    W[0, 2] = width / 2
    return W


def sweep(drive: Drive, t: int, K: np.ndarray, height: int, width: int, lidar: street.Lidar, mount,
          rng: np.random.Generator) -> street.LidarPoints:
    """Frame ``t``'s LiDAR returns (world points, and the primitive each hit) from the mount ``mount``."""
    return street.lidar_points(drive.scene_at(t), spin_window(K, height, width), height, width, lidar,
                               np.asarray(mount, np.float64), rng)


def _cars(prims: list) -> list[tuple[int, int]]:
    """(body, cabin) indices of the cars of a street scene (:func:`prjax.data.synthetic.car` adds them in pairs;
    a cabin returns 10 % of the pulses, a body at least 15 %)."""
    ret = [getattr(p, "lidar_return", None) for p in prims]
    return [(k, k + 1) for k in range(len(prims) - 1)
            if ret[k] is not None and ret[k] != 0.1 and ret[k + 1] == 0.1]


def _moving_cars(scene: dict, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """(x, z at frame 0, speed along z) of the moving cars: one ahead in the ego lane, two oncoming."""
    ground = scene["prims"][0]
    x_on = min(ground.road_x - ground.road_w / 4, -CLEAR)
    z_on = rng.uniform(8.0, 40.0)
    return [(rng.normal(0.0, 0.15), rng.uniform(12.0, 25.0), rng.uniform(6.0, 14.0)),
            (x_on, z_on, -rng.uniform(8.0, 15.0)), (x_on, z_on + rng.uniform(12.0, 25.0), -rng.uniform(8.0, 15.0))]


def street_drive(seed: int, index: int, split: str = "val", speed: float = 10.0, dt: float = 0.1) -> Drive:
    """The drive of street ``index`` (module docstring): the rig at ``speed`` m/s along the road."""
    scene, _ = street.street_scene(seed, index, split)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), synthetic.SPLITS[split], int(index), 50]))
    noise = rng.random((32, 32)).astype(np.float32)
    moving = _moving_cars(scene, rng)
    lanes = [0.0] + [x for x, _, _ in moving]
    prims = scene["prims"]
    drop = {k for car in _cars(prims) for k in car
            if min(abs(float(prims[car[0]].c[0]) - x) for x in lanes) < CLEAR}
    prims = [p for k, p in enumerate(prims) if k not in drop]
    movers = []
    for x, z, v in moving:
        movers.append(Mover((len(prims), len(prims) + 1), (0.0, 0.0, v)))
        prims += synthetic.car(rng, noise, x, z)
    return Drive(dict(scene, prims=prims), movers, (0.0, 0.0, float(speed)), float(dt))
