"""What a restored tree is checked for: the network's arrays and shapes, finite values and BatchNorm
variances >= 0 (:func:`check_tree`), and the SHA-256 written at save time (:func:`with_checksum`,
:func:`verify_checksum`)."""
from __future__ import annotations

import hashlib
import json

import jax
import numpy as np

from prjax.errors import CheckpointError


def _path_str(path) -> str:
    return "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)


def check_tree(got, expected, where: str, hint: str = "") -> None:
    """Raise :class:`CheckpointError` unless ``got`` has the arrays of ``expected`` (same paths and shapes)
    and every floating value is finite (and every BatchNorm variance >= 0). ``expected`` may hold
    ``jax.ShapeDtypeStruct`` leaves."""
    exp = {_path_str(p): tuple(np.shape(x)) for p, x in jax.tree_util.tree_leaves_with_path(expected)}
    have = {_path_str(p): x for p, x in jax.tree_util.tree_leaves_with_path(got)}
    missing, extra = sorted(set(exp) - set(have)), sorted(set(have) - set(exp))
    if missing or extra:
        raise CheckpointError(f"{where} does not fit the network: "
                              + (f"missing {missing[:4]}{' ...' if len(missing) > 4 else ''}; " if missing else "")
                              + (f"unexpected {extra[:4]}{' ...' if len(extra) > 4 else ''}." if extra else "")
                              + hint)
    bad = [(k, tuple(np.shape(have[k])), exp[k]) for k in sorted(exp) if tuple(np.shape(have[k])) != exp[k]]
    if bad:
        k, g, e = bad[0]
        raise CheckpointError(f"{where} does not fit the network: {k} has shape {g} in the checkpoint, "
                              f"the network expects {e} ({len(bad)} mismatching arrays)." + hint)
    for k, x in have.items():
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            raise CheckpointError(f"{where}: {k} holds non-finite values")
        if k.startswith("batch_stats/") and k.endswith("/var") and (a < 0).any():
            raise CheckpointError(f"{where}: {k} holds negative values (a BatchNorm variance)")


# ============================================================================ integrity
CHECKSUM_KEY = "sha256"    # a leaf of every saved state tree: the SHA-256 of all the other leaves


def tree_checksum(tree) -> np.ndarray:
    """SHA-256 (32 uint8) of a tree's leaves in path order: path, dtype, shape and bytes of each
    (the :data:`CHECKSUM_KEY` leaf itself excluded)."""
    h = hashlib.sha256()
    leaves = sorted((_path_str(p), x) for p, x in jax.tree_util.tree_leaves_with_path(tree))
    for path, x in leaves:
        if path == CHECKSUM_KEY:
            continue
        a = np.ascontiguousarray(np.asarray(x))
        h.update(f"{path}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), np.uint8).copy()


def _json_checksum(data: dict) -> str:
    rest = {k: v for k, v in data.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def with_checksum(tree: dict, json_item: bool = False) -> dict:
    """``tree`` plus its SHA-256 under :data:`CHECKSUM_KEY`, written at save time: of the arrays
    (:func:`tree_checksum`) of a state tree, or (``json_item``) of the JSON text of a data item."""
    return {**tree, CHECKSUM_KEY: _json_checksum(tree) if json_item else tree_checksum(tree)}


def verify_checksum(tree: dict, where: str, json_item: bool = False) -> dict:
    """``tree`` without its checksum; :class:`CheckpointError` when it does not match the contents (a bit
    flip, a truncated or partly overwritten file). Trees saved before prjax wrote checksums pass unchecked."""
    tree = dict(tree)
    saved = tree.pop(CHECKSUM_KEY, None)
    if saved is None:
        return tree
    ok = (saved == _json_checksum(tree) if json_item
          else np.array_equal(np.asarray(saved, np.uint8).ravel(), tree_checksum(tree)))
    if not ok:
        raise CheckpointError(f"{where} is corrupt: its {'data item' if json_item else 'arrays'} do not match "
                              "the SHA-256 checksum written when it was saved")
    return tree
