"""Shared test set-up: JAX's persistent compilation cache and data locations."""
import os
import pathlib

import jax
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
_CACHE = os.environ.get("PRJAX_JAX_CACHE", str(REPO / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# The real frames live beside the repository (never copied into it).
REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))


@pytest.fixture(scope="session")
def realdata():
    """Path of ../shared/realdata; skips the test with a clear reason when absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real test frames not found at {REALDATA} (set PRJAX_REALDATA)")
    return REALDATA
