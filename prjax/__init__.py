"""prjax: depth completion with the Plane-Residual representation in JAX/Flax.

Lee, Lee, Kweon, "Depth Completion using Plane-Residual Representation",
CVPR 2021. See README.md for the layout.
"""

__version__ = "0.1.0"


def enable_compilation_cache(directory: str | None = None) -> None:
    """Keep compiled steps across processes in JAX's persistent cache (the full network takes
    tens of seconds to compile on CPU). The directory is ``directory``, else ``$PRJAX_JAX_CACHE``,
    else ``<repo>/.jax_cache``; an already configured cache directory is left as it is."""
    import os
    import pathlib

    import jax

    if not jax.config.jax_compilation_cache_dir:
        default = pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
        jax.config.update("jax_compilation_cache_dir",
                          directory or os.environ.get("PRJAX_JAX_CACHE", str(default)))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
