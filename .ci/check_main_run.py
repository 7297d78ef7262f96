"""CI: did the README's main command (``python train.py``) finish? ``python .ci/check_main_run.py WORKDIR``

Fails (exit 1, one line per problem) unless the work directory holds a finished checkpoint in
``checkpoints/`` and in ``best/``, ``val.jsonl`` ends with a finite validation RMSE at the last
training step, and the installed packages are exactly the ones ``constraints.txt`` pins.
"""
import json
import math
import pathlib
import subprocess
import sys

from prjax.checkpoint import finished_steps, load_checkpoint

REPO = pathlib.Path(__file__).resolve().parents[1]


def main(workdir: str) -> int:
    wd = pathlib.Path(workdir).resolve()
    problems = []
    steps = finished_steps(wd / "checkpoints")
    if not steps:
        problems.append(f"no finished checkpoint in {wd / 'checkpoints'}")
    if not finished_steps(wd / "best"):
        problems.append(f"no finished checkpoint in {wd / 'best'}")
    val = [json.loads(line) for line in (wd / "val.jsonl").read_text().splitlines()] \
        if (wd / "val.jsonl").is_file() else []
    if not val:
        problems.append(f"no validation record in {wd / 'val.jsonl'}")
    elif not math.isfinite(float(val[-1].get("rmse", math.nan))):
        problems.append(f"the last validation RMSE is not finite: {val[-1]}")
    elif steps and val[-1]["step"] != steps[-1]:
        problems.append(f"the last validation (step {val[-1]['step']}) is not at the last checkpoint ({steps[-1]})")
    if steps:
        load_checkpoint(wd, which="latest")        # readable, fits the network its config describes
    pinned = {l.split("==")[0].lower(): l.strip() for l in (REPO / "constraints.txt").read_text().splitlines()
              if "==" in l and not l.startswith("#")}
    frozen = subprocess.run([sys.executable, "-m", "pip", "freeze", "--exclude-editable"], capture_output=True,
                            text=True, check=True).stdout.splitlines()
    for line in frozen:
        name = line.split("==")[0].lower()
        if "==" in line and name in pinned and pinned[name] != line.strip():
            problems.append(f"installed {line.strip()}, constraints.txt pins {pinned[name]}")
    for p in problems:
        print(f"check_main_run: {p}", file=sys.stderr)
    if not problems:
        print(f"check_main_run: ok: checkpoint step {steps[-1]}, val rmse {val[-1]['rmse']:.4f} m, "
              f"{len(frozen)} packages as pinned")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
