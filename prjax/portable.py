"""Export-only formulations: the switch that selects them (used by the ONNX export, prjax/export/).

A few of prjax's ops are written the way XLA runs them fastest, with primitives that ONNX and its
converter do not have (or have in a form ONNX Runtime rejects). Inside :func:`portable` the functions
below compute the *same values* (tests/test_onnx.py compares them) from ops that every ONNX runtime has:

* ``pr._encode`` (the plane cell of a depth): ``jnp.searchsorted``, a loop of ``lt_to`` comparisons that
  the converter has no conversion for -> the count of the cell boundaries at or below the depth (D - 1
  comparisons);
* ``layers.max_pool_3x3_s2``: a ``reduce_window`` max over (1, 3, 3, 1), which the converter makes a MaxPool
  over 4 spatial axes that ONNX Runtime rejects -> the maximum of the 9 strided slices of the ``-inf``-padded
  input;
* ``guided_filter._box_sum_axis`` (the box filter's window sums): a ``reduce_window`` sum of width 2r + 1,
  which the converter makes a Conv over 4 spatial axes that ONNX Runtime runs on its slow generic path
  (40 % of the time at 1216 x 352, D = 64) -> a depthwise convolution with a (2r + 1)-tap kernel of ones;
* ``model._pad`` in edge mode (the RGB padded to a multiple of 32): ``jnp.pad(mode="edge")`` concatenates an
  empty piece, whose ONNX Reshape target the converter writes with a 0, which ONNX reads as "keep this
  dimension" -> the input concatenated with its last row / column repeated.

Nothing else changes: the parameters, the graph structure and every other op are the ones training uses.

The switch is read while a function is traced. Module-level ``jax.jit`` functions cache their trace by
their arguments only, so :func:`portable` also enters ``jax.disable_jit()``: inside it every jitted
function runs its Python body (and reads the switch) while the export traces it; no cached trace of
either form is ever reused by the other.
"""
from __future__ import annotations

import contextlib
import contextvars

_PORTABLE = contextvars.ContextVar("prjax_portable", default=False)


def enabled() -> bool:
    """Whether the export-only formulations are selected (inside :func:`portable`)."""
    return _PORTABLE.get()


@contextlib.contextmanager
def portable():
    """Trace with the export-only formulations (see the module docstring)."""
    import jax  # noqa: PLC0415 -- `import prjax.portable` stays light (the switch itself needs no JAX)

    token = _PORTABLE.set(True)
    try:
        with jax.disable_jit():
            yield
    finally:
        _PORTABLE.reset(token)
