"""A traced network as one flat, constant-folded jaxpr of primitives, for the ONNX converter (which takes primitives
only): every call-like equation inlined (:func:`_run`), every equation on weights alone computed at export time
(:func:`_fold_constants`), traced with the export-only formulations of :mod:`prjax.portable` (:func:`_flat_jaxpr`)."""
from __future__ import annotations

import math

import jax
import numpy as np

from prjax import portable

FOLD_MIN_ELEMENTS = 1 << 16      # constant folding: results up to this size (or their largest input's) are stored

__all__ = ["FOLD_MIN_ELEMENTS"]


def _inner_jaxpr(eqn):
    """The ClosedJaxpr a call-like equation runs (jit, custom_jvp/vjp: inference needs no derivative), else None."""
    if eqn.primitive.name in ("custom_jvp_call", "custom_vjp_call"):
        return eqn.params["call_jaxpr"]
    if eqn.primitive.name in ("jit", "pjit", "closed_call"):
        return eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
    return None

def _read(env, v):
    return v.val if isinstance(v, jax.extend.core.Literal) else env[v]

def _run(eqns, env: dict) -> dict:
    """Bind ``eqns`` in order, reading their inputs from and writing their outputs to ``env`` (Var -> value),
    with every call-like equation inlined: under ``jax.make_jaxpr`` a flat jaxpr of primitives."""
    for eqn in eqns:
        ins = [_read(env, v) for v in eqn.invars]
        inner = _inner_jaxpr(eqn)
        if inner is not None:
            sub = dict(zip(inner.jaxpr.constvars, inner.consts))
            sub.update(zip(inner.jaxpr.invars, ins))
            _run(inner.jaxpr.eqns, sub)
            outs = [_read(sub, v) for v in inner.jaxpr.outvars]
        else:
            params = eqn.primitive.get_bind_params(eqn.params)
            subfuns, params = params if isinstance(params, tuple) else ([], params)
            outs = eqn.primitive.bind(*subfuns, *ins, **params)
            outs = outs if eqn.primitive.multiple_results else [outs]
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, jax.extend.core.DropVar):
                env[v] = x
    return env

def _size(v) -> int | None:
    shape = getattr(v.aval, "shape", None)
    if shape is None or not all(isinstance(d, (int, np.integer)) for d in shape):
        return None
    return math.prod(shape)

def _fold_constants(closed):
    """The same function with every equation on known values only (weights, literals, earlier ones) computed
    now, in one compiled call (constant folding: batch-norm scales, plane-count tables, resize weights), when
    its result is no larger than its largest input or :data:`FOLD_MIN_ELEMENTS` (a broadcast of a weight to an
    activation's shape stays an op). ``dim_as_value`` (a symbolic size) is never folded."""
    jaxpr = closed.jaxpr
    known = {v: _size(v) for v in jaxpr.constvars}
    folded, rest = [], []
    for eqn in jaxpr.eqns:
        ins = [v for v in eqn.invars if not isinstance(v, jax.extend.core.Literal)]
        sizes = [_size(v) for v in eqn.outvars]
        ok = (not eqn.effects and eqn.primitive.name != "dim_as_value" and all(v in known for v in ins)
              and None not in sizes
              and max(sizes, default=0) <= max([FOLD_MIN_ELEMENTS] + [known[v] or 0 for v in ins]))
        if ok:
            folded.append(eqn)
            known.update((v, n) for v, n in zip(eqn.outvars, sizes) if not isinstance(v, jax.extend.core.DropVar))
        else:
            rest.append(eqn)

    def is_known(v):
        return not isinstance(v, jax.extend.core.Literal) and v in known

    needed = list(dict.fromkeys([v for e in rest for v in e.invars if is_known(v)]
                                + [v for v in jaxpr.outvars if is_known(v)]))

    def compute(consts):
        env = _run(folded, dict(zip(jaxpr.constvars, consts)))
        return [env[v] for v in needed]

    values = jax.jit(compute)(list(closed.consts))

    def remaining(*xs):
        env = dict(zip(needed, values))
        env.update(zip(jaxpr.invars, xs))
        _run(rest, env)
        return [_read(env, v) for v in jaxpr.outvars]

    return jax.make_jaxpr(remaining)(*[jax.ShapeDtypeStruct(v.aval.shape, v.aval.dtype) for v in jaxpr.invars])

def _primitives(jaxpr) -> list[str]:
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            names.update(_primitives(sub))
    return sorted(names)

def _flat_jaxpr(fn, specs):
    """``fn`` traced with the export-only formulations (:mod:`prjax.portable`), flattened and constant-folded."""
    with portable.portable():
        traced = jax.make_jaxpr(fn)(*specs)

    def inline(*xs):
        env = dict(zip(traced.jaxpr.constvars, traced.consts))
        env.update(zip(traced.jaxpr.invars, xs))
        _run(traced.jaxpr.eqns, env)
        return [_read(env, v) for v in traced.jaxpr.outvars]

    return _fold_constants(jax.make_jaxpr(inline)(*specs))
