"""The output folder of ``prjax.project``: the layout :mod:`prjax.data.folder` reads, written frame by frame.

::

    <out>/rgb/<stem>.png        the camera image (undistorted to the pinhole of K.txt when the lens has a model)
    <out>/sparse/<stem>.png     uint16 depth, value = round(z * depth_scale), 0 = no point
    <out>/K.txt                 the pinhole K, 9 numbers row by row (intrinsics/<stem>.txt when frames differ)
    <out>/frames.txt            one line per frame: its sources, point counts and what was dropped, and why

Each frame's two files are written to temporary names and renamed into place, and its line is added to
``frames.txt`` after both, so an interrupted run leaves no half-written frame (a frame without its line is
rewritten by the next run). prjax never writes into a folder that holds an input; an ``--out`` that holds other
files is refused, and one that holds an earlier ``prjax.project`` output is replaced only with ``--overwrite``.
"""
from __future__ import annotations

import os
import pathlib
import shutil

import cv2
import numpy as np

from prjax.errors import OutputError, UsageError
from prjax.recording.projection import COUNT_KEYS

COLUMNS = ("name", "image", "cloud") + COUNT_KEYS + ("show_through", "dt_s")
HEADER = "# prjax.project frames (tab-separated): " + "\t".join(COLUMNS)
OWN = ("rgb", "sparse", "gt", "intrinsics", "K.txt", "frames.txt", "accumulate.txt")


def _inside(a: pathlib.Path, b: pathlib.Path) -> bool:
    a, b = a.resolve(), b.resolve()
    return a == b or b in a.parents


def check_out(out: pathlib.Path, inputs: list[pathlib.Path], overwrite: bool) -> None:
    """Refuse an ``--out`` that is an input or inside / around one, a file, or a folder of other files."""
    for inp in inputs:
        if inp is not None and (_inside(out, inp) or _inside(inp, out)):
            raise UsageError(f"--out {out} is or holds the input {inp}: prjax never writes among its inputs; "
                             f"choose another folder")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        foreign = sorted(p.name for p in out.iterdir() if p.name not in OWN)
        if foreign:
            raise UsageError(f"--out {out} holds files prjax.project did not write ({', '.join(foreign[:3])}"
                             f"{' ...' if len(foreign) > 3 else ''}); choose an empty or new folder")
        if not overwrite:
            raise UsageError(f"--out {out} holds an earlier prjax.project output; pass --overwrite to replace it "
                             f"or choose a new folder")


class Writer:
    """Writes frames into ``out`` (module docstring); ``K`` goes to K.txt when every frame has the same."""

    def __init__(self, out: pathlib.Path, overwrite: bool):
        self.out = out
        try:
            if overwrite:
                for name in OWN:
                    p = out / name
                    shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
            for d in ("rgb", "sparse"):
                (out / d).mkdir(parents=True, exist_ok=True)
            (out / "frames.txt").write_text(HEADER + "\n")
        except OSError as e:
            raise OutputError(f"--out {out}: cannot be written ({e.strerror or e})") from None
        self.Ks: dict[str, np.ndarray] = {}

    def _png(self, path: pathlib.Path, image: np.ndarray) -> pathlib.Path:
        tmp = path.with_name(f".{path.stem}.tmp.png")
        if not cv2.imwrite(str(tmp), image):
            raise OutputError(f"{path}: cannot be written (cv2.imwrite failed: disk full or no permission?)")
        return tmp

    def write(self, name: str, rgb: np.ndarray, encoded: np.ndarray, K: np.ndarray, line: str,
              gt: np.ndarray | None = None, gt_line: str | None = None) -> None:
        """One frame: rgb (H, W, 3) uint8 RGB, the uint16 map, its K and its frames.txt line; with ``gt`` (an
        accumulated target, :mod:`prjax.recording.accumulate`) also gt/<name>.png and its accumulate.txt line."""
        maps = {"rgb": cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), "sparse": encoded}
        if gt is not None:
            maps["gt"] = gt
        try:
            pairs = []
            for folder, image in maps.items():
                (self.out / folder).mkdir(exist_ok=True)
                pairs.append((self._png(self.out / folder / f"{name}.png", image), self.out / folder / f"{name}.png"))
            for tmp, final in pairs:
                os.replace(tmp, final)
            if gt_line is not None:
                with open(self.out / "accumulate.txt", "a") as f:
                    f.write(gt_line + "\n")
            with open(self.out / "frames.txt", "a") as f:
                f.write(line + "\n")
        except OSError as e:
            raise OutputError(f"{self.out}: frame {name} cannot be written ({e.strerror or e})") from None
        self.Ks[name] = np.asarray(K, np.float64)

    def finish(self) -> None:
        """K.txt (one K for all) or intrinsics/<stem>.txt (frames differ)."""
        if not self.Ks:
            return
        Ks = list(self.Ks.values())
        fmt = lambda K: " ".join(f"{x:.9g}" for x in K.reshape(-1)) + "\n"
        try:
            if all(np.array_equal(K, Ks[0]) for K in Ks):
                (self.out / "K.txt").write_text(fmt(Ks[0]))
            else:
                (self.out / "intrinsics").mkdir(exist_ok=True)
                for name, K in self.Ks.items():
                    (self.out / "intrinsics" / f"{name}.txt").write_text(fmt(K))
        except OSError as e:
            raise OutputError(f"{self.out}: the intrinsics cannot be written ({e.strerror or e})") from None


def frame_line(name: str, image: str, cloud: str, counts: dict, show_through: int, dt: float | None) -> str:
    vals = [name, image, cloud] + [str(int(counts[k])) for k in COUNT_KEYS]
    return "\t".join(vals + [str(show_through), "-" if dt is None else f"{dt:.6f}"])


def read_frames_txt(path) -> list[dict]:
    """frames.txt back as dicts (for tests and tools)."""
    return [dict(zip(COLUMNS, line.split("\t"))) for line in pathlib.Path(path).read_text().splitlines()
            if line and not line.startswith("#")]
