"""prjax: depth completion with the Plane-Residual representation in JAX/Flax.

Lee, Lee, Kweon, "Depth Completion using Plane-Residual Representation",
CVPR 2021. See README.md for the layout.
"""

import os as _os

__version__ = "0.1.0"

# XLA:CPU compiler flags prjax sets by default (the flags only concern the CPU backend; GPU and TPU
# ignore them). Measured on a 2-core Zen 4 (bench/RESULTS.md, section 10): with XLA's YNNPACK
# library fusions for convolutions and dots switched off, the NYU train step takes 0.79x the time.
CPU_XLA_FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=",)
_CPU_XLA_FLAGS_TESTED = ("0.10.",)      # jaxlib versions that know these flags (XLA aborts on unknown ones)


def set_default_xla_flags(environ=_os.environ) -> bool:
    """Append :data:`CPU_XLA_FLAGS` to ``XLA_FLAGS`` (only the ones not already there).

    Runs at ``import prjax``; it takes effect if JAX's backend has not started yet (XLA reads its flags
    once). Skipped when ``PRJAX_XLA_DEFAULTS=0`` or when the installed jaxlib is not one these flags
    were tested with. Returns whether flags were added.
    """
    if environ.get("PRJAX_XLA_DEFAULTS", "1") == "0":
        return False
    try:
        from importlib.metadata import version  # noqa: PLC0415
        if not version("jaxlib").startswith(_CPU_XLA_FLAGS_TESTED):
            return False
    except Exception:  # noqa: BLE001 -- no jaxlib metadata: leave XLA alone
        return False
    flags = environ.get("XLA_FLAGS", "")
    extra = [f for f in CPU_XLA_FLAGS if f.split("=")[0] not in flags]
    if extra:
        environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
    return bool(extra)


set_default_xla_flags()


def enable_compilation_cache(directory: str | None = None) -> None:
    """Keep compiled steps across processes in JAX's persistent cache (the full network takes
    tens of seconds to compile on CPU). The directory is ``directory``, else ``$PRJAX_JAX_CACHE``,
    else ``<repo>/.jax_cache``; an already configured cache directory is left as it is."""
    import jax  # noqa: PLC0415 -- `import prjax` (errors, paths, configs) does not need JAX

    if not jax.config.jax_compilation_cache_dir:
        default = _os.path.join(_os.path.dirname(_os.path.dirname(_os.path.abspath(__file__))), ".jax_cache")
        jax.config.update("jax_compilation_cache_dir", directory or _os.environ.get("PRJAX_JAX_CACHE", default))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
