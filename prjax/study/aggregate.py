"""The study's numbers over seeds (mean, sample std, min-max) and the paper's directions checked against them."""
from __future__ import annotations

import math
from typing import Iterable, Mapping, Sequence

import numpy as np

from prjax.study.variants import CLAIMS, TRAINED_KEYS, VARIANT_BY_KEY, Claim

__all__ = ["SPREAD_NAME", "compare", "rank_of_full", "summarize"]

SPREAD_NAME = "sample std over seeds (ddof=1)"


def summarize(results: Mapping[str, Sequence[dict]]) -> dict[str, dict]:
    """Per variant: n, per-seed RMSE, mean, std (ddof=1; 0 for one value), min, max, and the means of
    every metric, over the records without ``error``. Untrained baselines: one record, std 0."""
    out = {}
    for key, recs in results.items():
        ok = [r for r in recs if "error" not in r and r.get("metrics")]
        failed = [r for r in recs if "error" in r]
        if not ok:
            out[key] = {"n": 0, "failed": len(failed)}
            continue
        rmse = np.asarray([float(r["metrics"]["rmse"]) for r in ok], np.float64)
        metric_keys = sorted(set.intersection(*[set(r["metrics"]) for r in ok]))
        means = {k: float(np.mean([float(r["metrics"][k]) for r in ok])) for k in metric_keys}
        train_s = [r["train_seconds"] for r in ok if r.get("train_seconds") is not None]
        out[key] = {
            "n": len(ok), "failed": len(failed),
            "seeds": [r.get("seed") for r in ok],
            "rmse": rmse.tolist(),
            "mean": float(rmse.mean()),
            "std": float(rmse.std(ddof=1)) if len(rmse) > 1 else 0.0,
            "min": float(rmse.min()), "max": float(rmse.max()),
            "metrics": means,
            "trained": VARIANT_BY_KEY[key].trained if key in VARIANT_BY_KEY else True,
            "train_seconds_mean": float(np.mean(train_s)) if train_s else None,
        }
    return out


def compare(summary: Mapping[str, dict], claims: Iterable[Claim] = CLAIMS) -> list[dict]:
    """Each claim whose two variants were run: paper delta, our delta, spread, verdict.

    delta = RMSE(worse) - RMSE(better): positive means the paper's direction holds.
    spread = sqrt(std_better^2 + std_worse^2), the std of a difference of two single runs.
    Paired per seed where both variants have that seed: how many seeds agree.
    """
    rows = []
    for c in claims:
        a, b = summary.get(c.better), summary.get(c.worse)
        if not a or not b or not a.get("n") or not b.get("n"):
            continue
        pa = VARIANT_BY_KEY[c.better].paper_rmse if c.better in VARIANT_BY_KEY else None
        pb = VARIANT_BY_KEY[c.worse].paper_rmse if c.worse in VARIANT_BY_KEY else None
        delta = b["mean"] - a["mean"]
        spread = math.sqrt(a["std"] ** 2 + b["std"] ** 2)
        n_spread = min(a["n"] if a["trained"] else 99, b["n"] if b["trained"] else 99)
        have_spread = n_spread >= 2
        # paired by seed (an untrained baseline pairs with every seed)
        pairs = []
        sa = dict(zip(a["seeds"], a["rmse"]))
        sb = dict(zip(b["seeds"], b["rmse"]))
        if not a["trained"]:
            sa = {s: a["mean"] for s in sb}
        if not b["trained"]:
            sb = {s: b["mean"] for s in sa}
        for s in sorted(set(sa) & set(sb), key=str):
            pairs.append(sb[s] - sa[s])
        agree = sum(1 for d in pairs if d > 0)
        if not have_spread:
            verdict = "holds" if delta > 0 else "does not hold"
            verdict += " (single seed: no spread)"
        elif delta > 0:
            verdict = "holds" if delta > spread else "holds, but within the spread"
        else:
            verdict = "does not hold (reversed, within the spread)" if -delta <= spread \
                else "does not hold (reversed beyond the spread)"
        rows.append({
            "claim": c.text, "better": c.better, "worse": c.worse, "source": c.source,
            "paper_delta": None if pa is None or pb is None else pb - pa,
            "delta": delta, "spread": spread if have_spread else None,
            "holds": delta > 0, "significant": have_spread and abs(delta) > spread,
            "seeds_agree": agree, "seeds_paired": len(pairs), "verdict": verdict,
        })
    return rows


def rank_of_full(summary: Mapping[str, dict]) -> tuple[int, int] | None:
    """(rank of the full model, number of PR-Net variants run) by mean RMSE, 1 = best."""
    pr = [k for k in TRAINED_KEYS if k != "regression" and summary.get(k, {}).get("n")]
    if "full" not in pr:
        return None
    order = sorted(pr, key=lambda k: summary[k]["mean"])
    return order.index("full") + 1, len(pr)
