"""Procedural RGB-D scenes: the embedded default data source (no download needed).

Every image is ray cast in closed form against analytic primitives, for all
pixels at once in vectorised numpy (no per-pixel Python loop): a pinhole camera,
axis-aligned rooms, oriented boxes, spheres and capped vertical cylinders, an
infinite ground plane.  Surfaces carry checker, stripe, value-noise or plain
textures and are Lambertian-shaded, so colour edges and depth edges mostly agree
but not always (textures make colour edges inside a surface; some objects copy
the material of the wall behind them).

* ``indoor`` (NYU-like): a room (walls, floor, ceiling) with random boxes,
  spheres, cylinders and tables; depth 0.5-10 m; a point light under the ceiling.
  At 304x228 the intrinsics are those of the paper's NYU crop (Kinect K at
  640x480 halved and centre-cropped).
* ``outdoor`` (KITTI-like): ground plane with road, lane marks, pavements and
  grass; parked and driving cars (two boxes each); poles; trees; building
  facades; sky (depth 0, no measurement).  Depth beyond 80 m is 0 (invalid), as
  KITTI's annotations stop there.  At 1216x352 / 1216x256 K is KITTI's
  (fx = 721.5, bottom-centre crop of 1242x375).

Determinism: scene ``index`` of ``seed`` is drawn from
``np.random.default_rng(SeedSequence([seed, split_id, index]))`` (split_id 0 for
train, 1 for val, so train and val scenes are disjoint), independent of anything
else.  Sparse input: train draws depend on (seed, index, epoch) - a new draw each
epoch; val draws come from :func:`prjax.data.sparse.eval_rng` (index and seed only).
"""
from __future__ import annotations

import numpy as np

from prjax.data import sensor as sensor_lib
from prjax.data.io import draw_zoom, make_sample, zoom_range_of
from prjax.data.sparse import PATTERNS, draw_training_sparse, eval_rng, lidar_sparse, pattern_sparse

# NYU Depth V2 Kinect colour camera at 640x480 (MANIFEST / NYU toolbox).
NYU_K = np.array([[518.8579, 0.0, 325.5824], [0.0, 519.4696, 253.7362], [0.0, 0.0, 1.0]], np.float32)
# KITTI 2011_09_26 P_rect_02 at 1242x375.
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.8540], [0.0, 0.0, 1.0]], np.float32)
KITTI_FRAME = (375, 1242)  # (H, W) of the rectified 2011_09_26 frames

INDOOR_RANGE = (0.5, 10.0)
OUTDOOR_MAX = 80.0
SPLITS = {"train": 0, "val": 1}


def synthetic_intrinsics(scene: str, height: int, width: int) -> np.ndarray:
    """K of a synthetic frame of (height, width).

    indoor: the NYU Kinect K scaled by s = max(W / 608, H / 456) (0.5 for 304x228 as
    the paper's half-resolution, pixel-centre aligned as cv2.resize) and centre-cropped
    (8, 6 px at 304x228) - the same K as :class:`prjax.data.nyu.NYUDataset` gives.
    outdoor: KITTI K scaled by s = max(W / 1216, H / 352) (1 for both paper crops) and
    bottom-centre cropped from the scaled 1242x375 frame.
    """
    if scene == "indoor":
        s = max(width / 608.0, height / 456.0)
        K = NYU_K.copy()
        K[:2] *= s
        K[0, 2] = (NYU_K[0, 2] + 0.5) * s - 0.5 - (round(640 * s) - width) // 2
        K[1, 2] = (NYU_K[1, 2] + 0.5) * s - 0.5 - (round(480 * s) - height) // 2
    elif scene == "outdoor":
        s = max(width / 1216.0, height / 352.0)
        K = KITTI_K.copy()
        K[:2] *= s
        K[0, 2] -= np.floor((KITTI_FRAME[1] * s - width) / 2.0)
        K[1, 2] -= KITTI_FRAME[0] * s - height
    else:
        raise ValueError(f"scene must be 'indoor' or 'outdoor', got {scene!r}")
    K[2] = (0.0, 0.0, 1.0)
    return K.astype(np.float32)


# ----------------------------------------------------------------------------- materials

class Material:
    """Two colours mixed by a texture pattern: kind in solid | checker | stripes | noise | fbm | decals.

    ``fbm``: four octaves of value noise (a natural-looking texture); ``decals``: flat rectangles of
    other colours on the base colour (posters, windows, labels: colour edges without a depth edge)."""

    __slots__ = ("c1", "c2", "kind", "freq", "angle", "noise", "decals")

    def __init__(self, c1, c2, kind, freq, angle, noise, decals=()):
        self.c1 = np.asarray(c1, np.float32)
        self.c2 = np.asarray(c2, np.float32)
        self.kind, self.freq, self.angle, self.noise = kind, freq, angle, noise
        self.decals = tuple(decals)     # (a0, a1, b0, b1, rgb) rectangles in texture coordinates (metres)

    def pattern(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        f = self.freq
        if self.kind == "checker":
            return ((np.floor(a * f) + np.floor(b * f)) % 2).astype(np.float32, copy=False)
        if self.kind == "stripes":
            ca, sa = np.cos(self.angle), np.sin(self.angle)
            return (np.floor(a * np.float32(ca * f) + b * np.float32(sa * f)) % 2).astype(np.float32, copy=False)
        if self.kind == "noise":
            return _value_noise(self.noise, a * f, b * f)
        if self.kind == "fbm":
            t = sum(0.5 ** o * _value_noise(self.noise, a * f * 2 ** o + 7.3 * o, b * f * 2 ** o) for o in range(4))
            return np.clip((t / 1.875 - 0.5) * 2.0 + 0.5, 0, 1).astype(np.float32, copy=False)
        return np.zeros(a.shape, np.float32)

    def colour(self, a, b):
        if self.kind == "decals":
            col = np.repeat(self.c1[None], a.shape[0], axis=0)
            for a0, a1, b0, b1, c in self.decals:
                col[(a >= a0) & (a < a1) & (b >= b0) & (b < b1)] = c
            return col
        if self.kind == "solid":
            return np.broadcast_to(self.c1, (a.shape[0], 3))
        t = self.pattern(a, b)[:, None]
        return self.c1 + (self.c2 - self.c1) * t


def _value_noise(grid: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = grid.shape[0]
    a0 = np.floor(a)
    b0 = np.floor(b)
    fa = (a - a0).astype(np.float32)
    fb = (b - b0).astype(np.float32)
    fa = fa * fa * (3 - 2 * fa)
    fb = fb * fb * (3 - 2 * fb)
    i = a0.astype(np.int64) % n
    j = b0.astype(np.int64) % n
    i1 = (i + 1) % n
    j1 = (j + 1) % n
    top = grid[i, j] * (1 - fa) + grid[i1, j] * fa
    bot = grid[i, j1] * (1 - fa) + grid[i1, j1] * fa
    return top * (1 - fb) + bot * fb


def _random_colour(rng, lo=0.15, hi=0.95):
    return rng.uniform(lo, hi, size=3)


def _random_material(rng, noise_grid, kinds=("solid", "checker", "stripes", "noise"),
                     p=(0.3, 0.25, 0.2, 0.25), freq=(1.0, 6.0), rich: bool = False):
    if rich and rng.random() < 0.5:      # natural texture or flat decals instead
        kind = "fbm" if rng.random() < 0.5 else "decals"
    else:
        kind = str(rng.choice(kinds, p=p))
    c1 = _random_colour(rng)
    c2 = np.clip(c1 + rng.uniform(-0.45, 0.45, size=3), 0.02, 1.0)
    decals = ()
    if kind == "decals":
        n = int(rng.integers(3, 13))
        ca, cb = rng.uniform(-4.0, 10.0, n), rng.uniform(-1.0, 4.0, n)
        ha, hb = rng.uniform(0.05, 0.8, n), rng.uniform(0.05, 0.8, n)
        decals = tuple((ca[i] - ha[i], ca[i] + ha[i], cb[i] - hb[i], cb[i] + hb[i],
                        _random_colour(rng, 0.02, 1.0).astype(np.float32)) for i in range(n))
    return Material(c1, c2, kind, rng.uniform(*freq), rng.uniform(0, np.pi), noise_grid, decals)


# ----------------------------------------------------------------------------- primitives

_EYE = np.eye(3, dtype=np.float32)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)


class Room:
    """The inside of an axis-aligned box [lo, hi]; 6 faces with their own materials."""
    full_image = True

    def __init__(self, lo, hi, materials):
        self.lo = np.asarray(lo, np.float32)
        self.hi = np.asarray(hi, np.float32)
        self.materials = materials  # index = axis * 2 + (0 lo face | 1 hi face)

    # inward normal of face axis * 2 + (D > 0 along that axis: the hi face)
    NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    # texture axes of each face: x walls (z, y), floor / ceiling (x, z), z walls (x, y)
    TEX_AXES = ((2, 1), (2, 1), (0, 2), (0, 2), (0, 1), (0, 1))

    def intersect(self, o, D):
        best = face = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                dk = D[..., k]
                pos = dk > 0
                t = np.where(pos, self.hi[k] - o[k], self.lo[k] - o[k]) / dk
                t[~(t > 0)] = np.inf  # also NaN from 0 / 0
                f = (2 * k + pos).astype(np.int8)
                if best is None:
                    best, face = t, f
                else:
                    closer = t < best
                    best = np.where(closer, t, best)
                    face = np.where(closer, f, face)
        self._face = face
        return best

    def faces(self, flat_index):
        return self._face.reshape(-1)[flat_index]


class Box:
    """A box with half sizes ``half`` at ``centre``, turned by ``yaw`` about the vertical."""
    full_image = False

    def __init__(self, centre, half, yaw, material):
        self.c = np.asarray(centre, np.float32)
        self.h = np.asarray(half, np.float32)
        self.R = _rot_y(yaw)
        self.axis_aligned = yaw == 0.0
        self.material = material

    def corners(self):
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float32)
        return (s * self.h) @ self.R.T + self.c

    def intersect(self, o, D):
        if self.axis_aligned:
            ol, Dl = o - self.c, D
        else:
            ol = (o - self.c) @ self.R
            Dl = D @ self.R
        tn = tf = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):  # slabs, one axis at a time (reductions over a size-3 axis are slow)
                inv = 1.0 / Dl[..., k]
                t1 = (-self.h[k] - ol[k]) * inv
                t2 = (self.h[k] - ol[k]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                tn = lo if tn is None else np.maximum(tn, lo)
                tf = hi if tf is None else np.minimum(tf, hi)
        hit = (tn <= tf) & (tn > 1e-3)
        return np.where(hit, tn, np.inf)

    def normal_face(self, P, D):
        pl = P - self.c if self.axis_aligned else (P - self.c) @ self.R
        d = np.abs(np.abs(pl) - self.h)
        axis = np.where(d[:, 0] <= d[:, 1], 0, 1)
        axis = np.where(d[:, 2] < np.minimum(d[:, 0], d[:, 1]), 2, axis)
        sgn = np.sign(pl[np.arange(P.shape[0]), axis])[:, None]
        n = _EYE[axis] * sgn
        return (n if self.axis_aligned else n @ self.R.T), np.zeros(P.shape[0], np.int64)


class Sphere:
    full_image = False

    def __init__(self, centre, radius, material):
        self.c = np.asarray(centre, np.float32)
        self.r = np.float32(radius)
        self.material = material

    def corners(self):
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float32)
        return s * self.r + self.c

    def intersect(self, o, D):
        oc = o - self.c
        a = np.einsum("...i,...i->...", D, D)
        b = D @ oc
        cc = float(oc @ oc - self.r * self.r)
        disc = b * b - a * cc
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc >= 0) & (t > 1e-3), t, np.inf)

    def normal_face(self, P, D):
        return (P - self.c) / self.r, np.zeros(P.shape[0], np.int64)


class Cylinder:
    """A vertical cylinder (axis along world y) from y0 to y0 + height, with a top cap."""
    full_image = False

    def __init__(self, base, radius, height, material):
        self.b = np.asarray(base, np.float32)
        self.r = np.float32(radius)
        self.hgt = np.float32(height)
        self.material = material

    def corners(self):
        s = np.array([[i, j, k] for i in (-1, 1) for j in (0, 1) for k in (-1, 1)], np.float32)
        return s * np.array([self.r, self.hgt, self.r], np.float32) + self.b

    def intersect(self, o, D):
        ox, oz = o[0] - self.b[0], o[2] - self.b[2]
        Dx, Dy, Dz = D[..., 0], D[..., 1], D[..., 2]
        a = Dx * Dx + Dz * Dz
        bb = Dx * ox + Dz * oz
        cc = ox * ox + oz * oz - self.r * self.r
        disc = bb * bb - a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-bb - np.sqrt(disc)) / a
            y = o[1] + t * Dy
            side = (disc >= 0) & (t > 1e-3) & (y >= self.b[1]) & (y <= self.b[1] + self.hgt)
            ts = np.where(side, t, np.inf)
            top = self.b[1] + self.hgt
            tc = (top - o[1]) / Dy
            px = o[0] + tc * Dx - self.b[0]
            pz = o[2] + tc * Dz - self.b[2]
            cap = (tc > 1e-3) & (px * px + pz * pz <= self.r * self.r)
        return np.minimum(ts, np.where(cap, tc, np.inf))

    def normal_face(self, P, D):
        n = np.zeros_like(P)
        top = np.abs(P[:, 1] - (self.b[1] + self.hgt)) < 1e-3
        n[:, 0] = (P[:, 0] - self.b[0]) / self.r
        n[:, 2] = (P[:, 2] - self.b[2]) / self.r
        n[top] = (0.0, 1.0, 0.0)
        return n, np.zeros(P.shape[0], np.int64)


class Ground:
    """The plane y = 0 seen from above, shaded by :meth:`colour` (road, marks, pavement, grass)."""
    full_image = True

    def __init__(self, road_x, road_w, pave_w, rng, noise_grid):
        self.road_x, self.road_w, self.pave_w = road_x, road_w, pave_w
        self.noise = noise_grid
        self.asphalt = rng.uniform(0.18, 0.32) * np.array([1.0, 1.0, 1.05]) + rng.uniform(-0.02, 0.02, 3)
        self.pave = rng.uniform(0.45, 0.65) * np.ones(3) + rng.uniform(-0.05, 0.05, 3)
        self.grass = np.array([rng.uniform(0.15, 0.3), rng.uniform(0.35, 0.55), rng.uniform(0.1, 0.2)])
        self.lanes = int(rng.integers(1, 3))
        self.dash = rng.uniform(2.0, 4.0)

    def intersect(self, o, D):
        with np.errstate(divide="ignore"):
            t = -o[1] / D[..., 1]
        return np.where(D[..., 1] < -1e-6, t, np.inf)

    def normal_face(self, P, D):
        n = np.zeros_like(P)
        n[:, 1] = 1.0
        return n, np.zeros(P.shape[0], np.int64)

    def colour(self, P):
        x = P[:, 0] - self.road_x
        z = P[:, 2]
        ax = np.abs(x)
        half = np.float32(self.road_w / 2)
        region = (ax >= half).astype(np.int8) + (ax >= half + self.pave_w)  # 0 road, 1 pavement, 2 grass
        nz = _value_noise(self.noise, P[:, 0] * np.float32(3), z * np.float32(3))
        tiles = ((np.floor(P[:, 0] * 2) + np.floor(z * 2)) % 2).astype(np.float32)
        palette = np.stack([self.asphalt, self.pave, self.grass]).astype(np.float32)
        gain = np.where(region == 0, 0.85 + 0.3 * nz, np.where(region == 1, 0.9 + 0.15 * tiles, 0.7 + 0.6 * nz))
        col = palette[region] * gain[:, None]
        # lane marks: solid edge lines, dashed centre lines
        mark = np.abs(ax - (half - 0.25)) < 0.08
        lane_w = self.road_w / (2 * self.lanes)
        dashed = (z % (2 * self.dash)) < self.dash
        for k in range(-self.lanes + 1, self.lanes):
            mark |= (np.abs(x - k * lane_w) < 0.07) & dashed
        col[mark] = (0.85, 0.85, 0.8)
        return col


# ----------------------------------------------------------------------------- scenes

def _camera(rng, pos, yaw, pitch, roll):
    """Camera-to-world rotation (world: x right, y up, z forward; camera: y down)."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    P = np.array([[1, 0, 0], [0, cp, sp], [0, -sp, cp]], np.float32)  # pitch > 0 looks up
    cr, sr = np.cos(roll), np.sin(roll)
    Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]], np.float32)
    F = np.diag([1.0, -1.0, 1.0]).astype(np.float32)
    return np.asarray(pos, np.float32), (_rot_y(yaw) @ P @ Rz @ F).astype(np.float32)


def _indoor_scene(rng, noise_grid, clutter: bool = False):
    if clutter:   # 2-10 m deep rooms, more objects, furniture against the walls, more varied light
        W, L, Ht = rng.uniform(2.5, 7.0), rng.uniform(2.0, 10.0), rng.uniform(2.3, 3.3)
    else:
        W, L, Ht = rng.uniform(3.0, 6.0), rng.uniform(3.5, 7.5), rng.uniform(2.4, 3.0)
    lo, hi = np.array([-W / 2, 0.0, 0.0]), np.array([W / 2, Ht, L])
    wall = _random_material(rng, noise_grid, p=(0.45, 0.1, 0.2, 0.25), freq=(0.5, 3.0), rich=clutter)
    mats = []
    for face in range(6):
        if face == 2:    # floor
            mats.append(_random_material(rng, noise_grid, p=(0.1, 0.4, 0.25, 0.25), freq=(1.0, 4.0), rich=clutter))
        elif face == 3:  # ceiling
            mats.append(Material([0.85, 0.85, 0.82], [0.75, 0.75, 0.72], "solid", 1.0, 0.0, noise_grid))
        else:
            mats.append(wall if rng.random() < 0.6 else
                        _random_material(rng, noise_grid, p=(0.5, 0.1, 0.2, 0.2), freq=(0.5, 3.0), rich=clutter))
    room = Room(lo, hi, mats)
    cam = np.array([rng.uniform(-W / 4, W / 4), rng.uniform(1.0, 1.7), rng.uniform(0.2, min(0.8, L / 4))])
    yaw = rng.uniform(-0.6, 0.6)
    pitch = rng.uniform(-0.5, 0.15) if clutter else rng.uniform(-0.3, 0.05)
    roll = rng.uniform(-0.05, 0.05)
    prims = [room]
    if clutter:
        prims += _wall_furniture(rng, noise_grid, lo, hi, Ht)
    n_obj = int(rng.integers(5, 15)) if clutter else int(rng.integers(3, 9))
    for _ in range(n_obj):
        # place in front of the camera: distance, bearing within the field of view
        for _try in range(10):
            dist = rng.uniform(0.8, max(1.5, L - cam[2])) if clutter else rng.uniform(1.3, 6.5)
            bear = yaw + rng.uniform(-0.55, 0.55)
            x = cam[0] + dist * np.sin(bear)
            z = cam[2] + dist * np.cos(bear)
            if lo[0] + 0.4 < x < hi[0] - 0.4 and 0.4 < z < L - 0.4:
                break
        else:
            continue
        mat = mats[0] if rng.random() < 0.12 else _random_material(rng, noise_grid, rich=clutter)
        kind = rng.choice(["box", "sphere", "cylinder", "table"], p=(0.35, 0.2, 0.2, 0.25))
        if kind == "box":
            half = rng.uniform([0.15, 0.15, 0.15], [0.7, 0.8, 0.6])
            prims.append(Box([x, half[1], z], half, rng.uniform(0, np.pi), mat))
        elif kind == "sphere":
            r = rng.uniform(0.15, 0.5)
            y = r if rng.random() < 0.6 else rng.uniform(r, 1.5)
            prims.append(Sphere([x, y, z], r, mat))
        elif kind == "cylinder":
            r = rng.uniform(0.08, 0.4)
            prims.append(Cylinder([x, 0.0, z], r, rng.uniform(0.3, min(2.2, Ht - 0.1)), mat))
        else:
            top_h = rng.uniform(0.68, 0.8)
            hx, hz = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.6)
            yaw_t = rng.uniform(0, np.pi)
            prims.append(Box([x, top_h - 0.025, z], [hx, 0.025, hz], yaw_t, mat))
            leg = mat if rng.random() < 0.5 else _random_material(rng, noise_grid)
            R = _rot_y(yaw_t)
            for sx in (-1, 1):
                for sz in (-1, 1):
                    off = R @ np.array([sx * (hx - 0.05), 0.0, sz * (hz - 0.05)])
                    prims.append(Box([x + off[0], (top_h - 0.05) / 2, z + off[2]],
                                     [0.025, (top_h - 0.05) / 2, 0.025], yaw_t, leg))
            if rng.random() < 0.5:  # something on the table
                r = rng.uniform(0.06, 0.15)
                prims.append(Sphere([x, top_h + r, z], r, _random_material(rng, noise_grid)))
    light = np.array([rng.uniform(-W / 3, W / 3), Ht - 0.2, rng.uniform(min(1.0, L / 2), max(1.0, L - 0.5))])
    origin, R = _camera(rng, cam, yaw, pitch, roll)
    ambient = rng.uniform(0.12, 0.5) if clutter else rng.uniform(0.25, 0.4)
    return dict(prims=prims, origin=origin, R=R, light=light, sun=None, ambient=ambient, sky=False, fog=0.0)


def _wall_furniture(rng, noise_grid, lo, hi, room_height) -> list:
    """1-4 cabinets, shelves and doors flush with the side and back walls of the room."""
    out = []
    for _ in range(int(rng.integers(1, 5))):
        mat = _random_material(rng, noise_grid, rich=True)
        width, height = rng.uniform(0.4, 2.0), rng.uniform(0.4, min(2.3, room_height - 0.05))
        depth = rng.uniform(0.05, 0.6)
        wall = rng.integers(0, 3)          # 0 left, 1 right, 2 back
        if wall == 2:
            x = rng.uniform(lo[0] + width / 2, max(lo[0] + width / 2, hi[0] - width / 2))
            out.append(Box([x, height / 2, hi[2] - depth / 2], [width / 2, height / 2, depth / 2], 0.0, mat))
        else:
            z = rng.uniform(1.0, max(1.0, hi[2] - width / 2))
            x = lo[0] + depth / 2 if wall == 0 else hi[0] - depth / 2
            out.append(Box([x, height / 2, z], [depth / 2, height / 2, width / 2], 0.0, mat))
    return out


def car(rng, noise_grid, x: float, z: float) -> list:
    """A car at (x, z) on the ground: a body box and a glass cabin box (their ``lidar_return``: the share of
    LiDAR pulses that come back, low on glass and dark paint; :mod:`prjax.data.street`)."""
    L, Wc, Hc = rng.uniform(3.8, 4.9), rng.uniform(1.6, 1.95), rng.uniform(0.75, 0.95)
    yaw = rng.normal(0.0, 0.06) + (np.pi if rng.random() < 0.2 else 0.0)
    body = Material(_random_colour(rng, 0.05, 0.95), [0.1, 0.1, 0.1], "solid", 1.0, 0.0, noise_grid)
    body_box = Box([x, 0.25 + Hc / 2, z], [Wc / 2, Hc / 2, L / 2], yaw, body)
    glass = Material([0.15, 0.18, 0.22], body.c1 * 0.6, "stripes", rng.uniform(1.0, 3.0), 0.0, noise_grid)
    ch = rng.uniform(0.4, 0.6)
    cabin = Box([x, 0.25 + Hc + ch / 2, z + rng.uniform(-0.3, 0.2)], [Wc / 2 - 0.08, ch / 2, L * 0.28], yaw, glass)
    body_box.lidar_return = float(np.clip(3.0 * float(body.c1 @ np.array([0.299, 0.587, 0.114])), 0.15, 1.0))
    cabin.lidar_return = 0.1
    return [body_box, cabin]


def _outdoor_scene(rng, noise_grid):
    road_w = rng.uniform(6.0, 11.0)
    road_x = rng.uniform(-2.5, 1.0)  # the camera drives in a right-hand lane
    pave_w = rng.uniform(1.5, 4.0)
    ground = Ground(road_x, road_w, pave_w, rng, noise_grid)
    prims = [ground]
    edge = road_w / 2 + pave_w
    for side in (-1, 1):  # building facades
        z = rng.uniform(-5.0, 15.0)
        while z < 110:
            length = rng.uniform(8.0, 35.0)
            depth = rng.uniform(8.0, 15.0)
            height = rng.uniform(5.0, 25.0)
            setback = rng.uniform(0.0, 6.0)
            if rng.random() < 0.8:
                x = road_x + side * (edge + setback + depth / 2)
                kind = rng.choice(["checker", "stripes", "noise", "solid"], p=(0.4, 0.3, 0.2, 0.1))
                c1 = _random_colour(rng, 0.3, 0.9)
                c2 = c1 * rng.uniform(0.3, 0.7)  # windows darker than the wall
                mat = Material(c1, c2, str(kind), rng.uniform(0.4, 1.0), 0.0 if rng.random() < 0.5 else np.pi / 2,
                               noise_grid)
                prims.append(Box([x, height / 2, z + length / 2], [depth / 2, height / 2, length / 2], 0.0, mat))
            z += length + rng.uniform(0.0, 12.0)
    z = rng.uniform(3.0, 8.0)
    while z < 70:  # cars
        if rng.random() < 0.75:
            lane = rng.random()
            if lane < 0.6:  # parked at either kerb
                x = road_x + rng.choice([-1, 1]) * (road_w / 2 - rng.uniform(0.9, 1.3))
            else:
                x = road_x + rng.uniform(-road_w / 2 + 1.2, road_w / 2 - 1.2)
            prims += car(rng, noise_grid, x, z)
        z += rng.uniform(5.5, 14.0)
    for _ in range(int(rng.integers(2, 7))):  # poles
        side = rng.choice([-1, 1])
        x = road_x + side * (road_w / 2 + rng.uniform(0.3, pave_w))
        pole = Material(_random_colour(rng, 0.2, 0.6), [0.8, 0.8, 0.8], "stripes" if rng.random() < 0.3 else "solid",
                        1.0, np.pi / 2, noise_grid)
        prims.append(Cylinder([x, 0.0, rng.uniform(4.0, 60.0)], rng.uniform(0.06, 0.18), rng.uniform(3.0, 8.0), pole))
    for _ in range(int(rng.integers(0, 5))):  # trees on the grass side
        side = rng.choice([-1, 1])
        x = road_x + side * (edge + rng.uniform(0.5, 4.0))
        zt = rng.uniform(6.0, 60.0)
        th = rng.uniform(1.5, 3.0)
        bark = Material([0.3, 0.22, 0.15], [0.2, 0.15, 0.1], "noise", 6.0, 0.0, noise_grid)
        prims.append(Cylinder([x, 0.0, zt], rng.uniform(0.1, 0.25), th, bark))
        leaves = Material([0.12, 0.35, 0.1], [0.25, 0.5, 0.15], "noise", rng.uniform(2.0, 5.0), 0.0, noise_grid)
        r = rng.uniform(1.0, 2.5)
        prims.append(Sphere([x, th + r * 0.8, zt], r, leaves))
    cam = np.array([0.0, rng.uniform(1.6, 1.7), 0.0])
    origin, R = _camera(rng, cam, rng.normal(0.0, 0.03), rng.normal(0.0, 0.01), rng.normal(0.0, 0.005))
    sun = np.array([rng.uniform(-0.6, 0.6), rng.uniform(0.4, 0.9), rng.uniform(-0.5, 0.6)])
    sun /= np.linalg.norm(sun)
    return dict(prims=prims, origin=origin, R=R, light=None, sun=sun, ambient=rng.uniform(0.35, 0.5),
                sky=True, fog=rng.uniform(0.003, 0.01))


# ----------------------------------------------------------------------------- renderer

def _pixel_block(prim, origin, R, K, h, w):
    """The image rectangle (slices) that may contain ``prim``, from its projected corners."""
    if prim.full_image:
        return slice(0, h), slice(0, w)
    c = (prim.corners() - origin) @ R  # world -> camera coordinates
    if np.any(c[:, 2] < 0.05):
        return slice(0, h), slice(0, w)
    u = K[0, 0] * c[:, 0] / c[:, 2] + K[0, 2]
    v = K[1, 1] * c[:, 1] / c[:, 2] + K[1, 2]
    u0, u1 = int(max(np.floor(u.min()) - 1, 0)), int(min(np.ceil(u.max()) + 2, w))
    v0, v1 = int(max(np.floor(v.min()) - 1, 0)), int(min(np.ceil(v.max()) + 2, h))
    if u0 >= u1 or v0 >= v1:
        return None
    return slice(v0, v1), slice(u0, u1)


def _cast_rays(scene: dict, K: np.ndarray, h: int, w: int):
    """(world ray directions (H, W, 3), distance along them to the nearest hit, its primitive or -1) of
    every pixel; the distance along a ray equals the depth along the camera axis."""
    origin, R = scene["origin"], scene["R"]
    u = (np.arange(w, dtype=np.float32) - K[0, 2]) / K[0, 0]
    v = (np.arange(h, dtype=np.float32) - K[1, 2]) / K[1, 1]
    d_cam = np.empty((h, w, 3), np.float32)
    d_cam[..., 0] = u[None, :]
    d_cam[..., 1] = v[:, None]
    d_cam[..., 2] = 1.0
    D = d_cam @ R.T  # world ray directions; t along D equals depth along the camera axis
    t_best = np.full((h, w), np.inf, np.float32)
    id_best = np.full((h, w), -1, np.int32)
    for k, prim in enumerate(scene["prims"]):
        blk = _pixel_block(prim, origin, R, K, h, w)
        if blk is None:
            continue
        t = prim.intersect(origin, D[blk])
        better = t < t_best[blk]
        np.copyto(t_best[blk], t, where=better)
        np.copyto(id_best[blk], k, where=better)
    return D, t_best, id_best


def render(scene: dict, K: np.ndarray, height: int, width: int, rng: np.random.Generator):
    """Ray cast ``scene``: returns (rgb (H, W, 3) float32 [0, 1], depth (H, W) float32 m, 0 = none)."""
    h, w = height, width
    origin = scene["origin"]
    D, t_best, id_best = _cast_rays(scene, K, h, w)
    n_pix = h * w
    rgb = np.zeros((n_pix, 3), np.float32)
    normal = np.zeros((n_pix, 3), np.float32)
    hit = id_best >= 0
    Df = D.reshape(n_pix, 3)
    P_all = origin + np.where(hit, t_best, 0).reshape(n_pix, 1) * Df
    ids = id_best.reshape(-1)
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(-1, len(scene["prims"]) + 1))
    for k, prim in enumerate(scene["prims"]):
        sel = order[bounds[k + 1]:bounds[k + 2]]
        if sel.size == 0:
            continue
        P = P_all[sel]
        if isinstance(prim, Room):
            face = prim.faces(sel)
            normal[sel] = Room.NORMALS[face]
            col = np.empty((sel.size, 3), np.float32)
            for f in np.flatnonzero(np.bincount(face, minlength=6)):
                fs = face == f
                ia, ib = Room.TEX_AXES[f]
                Pf = P[fs]
                col[fs] = prim.materials[f].colour(Pf[:, ia], Pf[:, ib])
            rgb[sel] = col
            continue
        n, face = prim.normal_face(P, Df[sel])
        normal[sel] = n
        if isinstance(prim, Ground):
            rgb[sel] = prim.colour(P)
            continue
        an = np.abs(n)
        # texture coordinates: the two world axes across the dominant normal axis
        top = an[:, 1] >= np.maximum(an[:, 0], an[:, 2])
        a = np.where(top | (an[:, 0] < an[:, 2]), P[:, 0], P[:, 2])
        b = np.where(top, P[:, 2], P[:, 1])
        rgb[sel] = prim.material.colour(a, b)
    rgb = rgb.reshape(h, w, 3)
    normal = normal.reshape(h, w, 3)
    P_all = P_all.reshape(h, w, 3)

    # Lambertian shading
    if scene["sun"] is not None:
        lam = np.clip(normal @ scene["sun"].astype(np.float32), 0, None)
    else:
        L = scene["light"].astype(np.float32) - P_all
        dist2 = np.einsum("...i,...i->...", L, L)
        lam = np.clip(np.einsum("...i,...i->...", normal, L) / np.sqrt(dist2 + 1e-6), 0, None)
        lam = lam * np.minimum(1.0, 6.0 / (dist2 + 1.0))
    amb = scene["ambient"]
    rgb *= (amb + (1 - amb) * lam)[..., None]
    depth = np.where(hit, t_best, 0).astype(np.float32)
    if scene["fog"] > 0:
        fog = (1 - np.exp(np.float32(-scene["fog"]) * depth))[..., None]
        rgb += (np.float32(0.75) - rgb) * fog
    if scene["sky"]:
        miss = ~hit
        Dm = D[miss]
        up = np.clip(Dm[:, 1] / np.sqrt(np.einsum("ij,ij->i", Dm, Dm)), 0, 1)[:, None]
        horizon = np.array([0.8, 0.85, 0.9], np.float32)
        rgb[miss] = horizon + (np.array([0.35, 0.55, 0.9], np.float32) - horizon) * up
        depth[depth > OUTDOOR_MAX] = 0
    else:
        lo, hi = INDOOR_RANGE
        depth[(depth < lo) | (depth > hi)] = 0
    rgb = rgb + np.float32(0.01) * rng.standard_normal((h, w, 1), dtype=np.float32)  # sensor grain
    return np.clip(rgb, 0, 1).astype(np.float32), depth.astype(np.float32)


def make_scene(scene: str, rng: np.random.Generator, clutter: bool = False) -> dict:
    noise = rng.random((32, 32)).astype(np.float32)
    if scene == "indoor":
        return _indoor_scene(rng, noise, clutter)
    if scene == "outdoor":
        return _outdoor_scene(rng, noise)
    raise ValueError(f"scene must be 'indoor' or 'outdoor', got {scene!r}")


def render_frame(scene: str, height: int, width: int, seed: int, index: int, split: str = "train",
                 clutter: bool = False, zoom: float = 1.0):
    """(rgb, depth, K) of scene ``index`` of ``seed``: always the same image. ``zoom`` multiplies the
    focal length (the same scene through a longer lens: what a crop of a higher-resolution image sees)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SPLITS[split], int(index)]))
    K = synthetic_intrinsics(scene, height, width)
    K[0, 0] *= zoom
    K[1, 1] *= zoom
    sc = make_scene(scene, rng, clutter)
    rgb, depth = render(sc, K, height, width, rng)
    return rgb, depth, K


class SyntheticDataset:
    """Procedural RGB-D frames implementing the dataset protocol (len, get(index, epoch)).

    ``sparse`` = "uniform" (``num_sparse`` random valid pixels) or "lidar"
    (:func:`prjax.data.sparse.lidar_sparse`).  Train sparse draws change every
    epoch; val draws depend on the index (and seed) only.

    Options that make the frames more like real ones (``pretrained/RESEARCH.md`` measures each):

    * ``density_range=(lo, hi)`` (train only, ``hi > 0``): each frame gets
      ``density * H * W`` points, ``density`` log-uniform in [lo, hi] (points per pixel),
      instead of ``num_sparse``;
    * ``patterns`` (train only): each frame draws its sparse pattern from these names of
      :data:`prjax.data.sparse.PATTERNS` (uniform, scanlines, keypoints); validation draws
      ``num_sparse`` points in ``eval_pattern`` (uniform by default);
    * ``sensor``: the depth (ground truth, and the sparse points drawn from it) is that of a
      structured-light sensor (:func:`prjax.data.sensor.structured_light`: noise, quantisation,
      holes); train frames get a new sensor draw every epoch, val frames a fixed one;
    * ``appearance`` (train only): camera effects on the RGB (:func:`prjax.data.sensor.photometric`);
    * ``rgb_dropout`` (train only): the probability that a frame's RGB is replaced by a flat grey
      image of random brightness, so that the network also learns to complete depth from the
      sparse points alone and leans less on appearance cues that differ between rendered and
      real images;
    * ``clutter``: indoor rooms 2-10 m deep with more objects, furniture against the walls, and natural
      (fBm) and decal textures (colour edges without a depth edge);
    * ``zoom_range=(lo, hi)`` (train only): the focal length of each frame is multiplied by a factor
      log-uniform in [lo, hi], so that a 96x128 training frame also looks like a crop of a 2-4x
      larger image (objects, edges and textures as large in pixels as at 640x480).
    """

    def __init__(self, scene: str = "indoor", size: int = 2048, height: int = 228, width: int = 304,
                 seed: int = 0, split: str = "train", sparse: str = "uniform", num_sparse: int = 500,
                 density_range=(0.0, 0.0), patterns=("uniform",), sensor: bool = False, appearance: bool = False,
                 clutter: bool = False, rgb_dropout: float = 0.0, zoom_range=(1.0, 1.0),
                 eval_pattern: str = "uniform"):
        if scene not in ("indoor", "outdoor"):
            raise ValueError(f"scene must be 'indoor' or 'outdoor', got {scene!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        if sparse not in ("uniform", "lidar"):
            raise ValueError(f"sparse must be 'uniform' or 'lidar' for synthetic data, got {sparse!r}")
        if size <= 0 or height <= 0 or width <= 0:
            raise ValueError(f"size, height and width must be positive, got {size}, {height}, {width}")
        lo, hi = (float(x) for x in density_range)
        if hi > 0 and not 0 < lo <= hi:
            raise ValueError(f"density_range must be (lo, hi) with 0 < lo <= hi, got {tuple(density_range)}")
        bad = [p for p in patterns if p not in PATTERNS]
        if bad or not patterns:
            raise ValueError(f"patterns must be a non-empty subset of {PATTERNS}, got {tuple(patterns)}")
        self.scene, self.size, self.height, self.width = scene, int(size), int(height), int(width)
        self.seed, self.split, self.sparse, self.num_sparse = int(seed), split, sparse, int(num_sparse)
        self.density_range, self.patterns = (lo, hi), tuple(patterns)
        if eval_pattern not in PATTERNS:
            raise ValueError(f"eval_pattern must be one of {PATTERNS}, got {eval_pattern!r}")
        self.eval_pattern = eval_pattern
        if not 0.0 <= rgb_dropout <= 1.0:
            raise ValueError(f"rgb_dropout must be a probability, got {rgb_dropout}")
        self.sensor, self.appearance, self.clutter = bool(sensor), bool(appearance), bool(clutter)
        self.rgb_dropout = float(rgb_dropout)
        self.zoom_range = zoom_range_of(zoom_range)
        self.K = synthetic_intrinsics(scene, self.height, self.width)

    def __len__(self) -> int:
        return self.size

    def sparse_rng(self, index: int, epoch: int) -> np.random.Generator:
        if self.split == "train":
            return np.random.default_rng(np.random.SeedSequence([self.seed, 2, int(index), int(epoch)]))
        return eval_rng(index, self.seed)

    def get(self, index: int, epoch: int = 0) -> dict:
        if not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for {self.size} samples")
        zoom = 1.0
        if self.split == "train" and self.zoom_range != (1.0, 1.0):
            zoom = draw_zoom(self.zoom_range, self.seed, 4, index, epoch)
        rgb, depth, K = render_frame(self.scene, self.height, self.width, self.seed, index, self.split,
                                     self.clutter, zoom)
        rng = self.sparse_rng(index, epoch)
        if self.sensor:
            depth = sensor_lib.structured_light(depth, rgb, rng, max_range=INDOOR_RANGE[1])
        if self.appearance and self.split == "train":
            rgb = sensor_lib.photometric(rgb, rng)
        if self.rgb_dropout and self.split == "train" and rng.random() < self.rgb_dropout:
            rgb = np.full_like(rgb, rng.uniform(0.1, 0.9))
        if self.sparse == "lidar":
            sparse = lidar_sparse(depth, K, rng)
        elif self.split == "train":
            sparse = draw_training_sparse(depth, rgb, rng, num=self.num_sparse, density_range=self.density_range,
                                          patterns=self.patterns)
        else:
            sparse = pattern_sparse(self.eval_pattern, depth, rgb, self.num_sparse, rng)
        return make_sample(rgb, sparse, depth, K, f"synthetic/{self.scene}/{self.split}/{self.seed}/{index}")

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
