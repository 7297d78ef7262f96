"""Training logs: the JSONL files (``train.jsonl``, ``val.jsonl``), the window of metrics between two log
steps, and the printed lines."""
from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from prjax.errors import OutputError
from prjax.paths import absolute

__all__ = ["JsonlWriter", "Window", "fmt_percent", "fmt_time", "read_jsonl", "train_line", "train_record", "val_line"]


class JsonlWriter:
    """Appends one JSON object per line (process 0 only); ``truncate_after(step)`` on resume."""

    def __init__(self, path, enabled: bool):
        self.path = absolute(path)
        self.enabled = enabled

    def truncate_after(self, step: int) -> None:
        """Drop records with step > ``step`` (written after the checkpoint we resume from)."""
        if not (self.enabled and self.path.is_file()):
            return
        keep = []
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            if rec.get("step", 0) <= step:
                keep.append(line)
        self._write("".join(l + "\n" for l in keep), "w")

    def write(self, record: dict) -> None:
        if self.enabled:
            self._write(json.dumps(record, default=float) + "\n", "a")

    def _write(self, text: str, mode: str) -> None:
        try:
            with open(self.path, mode) as f:
                f.write(text)
        except OSError as e:
            raise OutputError(f"cannot write the training log {self.path}: {e}") from e


def read_jsonl(path) -> list[dict]:
    """The records of a JSONL log (missing file: none; lines cut by a kill are skipped)."""
    p = absolute(path)
    if not p.is_file():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def fmt_percent(fraction: float) -> str:
    """``20%`` / ``99.9%`` / ``0.05%``: a share as given, never rounded to 0 % or 100 % (``{:.0%}`` said 100 % of
    the points for 0.999)."""
    return f"{100 * float(fraction):.6g}%"


def fmt_time(seconds: float | None) -> str:
    """``1h02m03s`` / ``2m03s`` / ``3s`` (``n/a`` for None)."""
    if seconds is None:
        return "n/a"
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


@dataclasses.dataclass
class Window:
    """Metrics of the steps since the last log: device arrays not yet fetched, host values fetched."""
    device: list = dataclasses.field(default_factory=list)     # (step, metrics on the device)
    host: list = dataclasses.field(default_factory=list)       # (step, metrics dict of floats)
    t0: float = dataclasses.field(default_factory=time.time)


def train_record(window: Window, step: int, steps_per_epoch: int, now: float) -> dict:
    """The ``train.jsonl`` record of the steps in ``window`` (host values): their means, the last lr."""
    n = len(window.host)
    last = window.host[-1][1]
    rec = {"step": step, "epoch": step / steps_per_epoch}
    rec.update({k: float(np.mean([m[k] for _, m in window.host])) for k in last})
    rec["lr"] = last["lr"]                     # lr of this step, not the mean
    rec["step_time"] = (now - window.t0) / max(1, n)
    rec["num_steps"] = n
    return rec


def train_line(rec: dict, total_steps: int, steps_per_epoch: int, eta_seconds: float) -> str:
    """The printed line of a train record (without a progress bar)."""
    step = rec["step"]
    terms = " ".join(f"{k} {rec[k]:.4f}" for k in ("depth_l1", "ce", "ce_refined", "residual") if k in rec)
    return (f"train step {step}/{total_steps} epoch {step / steps_per_epoch:.2f}: "
            f"loss {rec['loss']:.4f} {terms} lr {rec['lr']:.1e} | {rec['step_time']:.2f} s/step, "
            f"ETA {fmt_time(eta_seconds)}")


def val_line(step: int, epoch: int, results: dict, main_variant: str) -> str:
    """The printed line of a validation: the main variant's metrics and the reference read-outs."""
    v = results[main_variant]
    msg = (f"val   step {step} epoch {epoch}: rmse {v['rmse']:.4f} mae {v['mae']:.4f} "
           f"rel {v['rel']:.4f} d1 {v['delta1']:.3f} | mean-sparse rmse {results['mean_sparse']['rmse']:.4f}")
    if "linear_prior" in results:
        msg += (f" | linear rmse {results['linear_prior']['rmse']:.4f} "
                f"mae {results['linear_prior']['mae']:.4f}")
    if "plane_expectation" in results:
        msg += (f" | planes-only rmse {results['plane_expectation']['rmse']:.4f}"
                f", argmax-decode rmse {results['argmax_decode']['rmse']:.4f}")
    return msg
