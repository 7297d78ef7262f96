"""prjax/__init__.py: the XLA:CPU flag defaults set at import."""
import importlib.metadata
import os

import jax
import jax.numpy as jnp
import pytest

import prjax

FLAG = prjax.CPU_XLA_FLAGS[0]
NAME = FLAG.split("=")[0]
TESTED = importlib.metadata.version("jaxlib").startswith(prjax._CPU_XLA_FLAGS_TESTED)


@pytest.mark.skipif(not TESTED, reason="installed jaxlib is not one the flags were tested with")
def test_flags_are_appended_once_and_user_flags_kept():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert prjax.set_default_xla_flags(env)
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {FLAG}"
    assert not prjax.set_default_xla_flags(env)                 # idempotent
    assert env["XLA_FLAGS"].count(NAME) == 1
    mine = {"XLA_FLAGS": f"{NAME}=individual_dot"}              # the user's own value wins
    assert not prjax.set_default_xla_flags(mine) and mine["XLA_FLAGS"] == f"{NAME}=individual_dot"
    empty = {}
    assert prjax.set_default_xla_flags(empty) and empty["XLA_FLAGS"] == FLAG


def test_opt_out_and_untested_jaxlib(monkeypatch):
    env = {"PRJAX_XLA_DEFAULTS": "0"}
    assert not prjax.set_default_xla_flags(env) and "XLA_FLAGS" not in env
    monkeypatch.setattr(prjax, "_CPU_XLA_FLAGS_TESTED", ("99.",))
    env = {}
    assert not prjax.set_default_xla_flags(env) and "XLA_FLAGS" not in env


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA:CPU flags")
def test_the_default_is_in_effect_in_this_process():
    if FLAG not in os.environ.get("XLA_FLAGS", "").split():
        pytest.skip(f"XLA_FLAGS of this process do not carry prjax's default: {os.environ.get('XLA_FLAGS')!r}")
    x, k = jnp.ones((1, 8, 8, 4)), jnp.ones((3, 3, 4, 4))
    f = jax.jit(lambda x, k: jax.lax.conv_general_dilated(x, k, (1, 1), "SAME",
                                                          dimension_numbers=("NHWC", "HWIO", "NHWC")))
    hlo = f.lower(x, k).compile().as_text()
    assert "convolution" in hlo and "ynn_fusion" not in hlo


def test_pyproject_lists_every_package():
    """pyproject.toml lists the packages (a package-dir mapping puts pretrained/ in as prjax.pretrained, which a
    packages.find result cannot take): every folder of prjax/ with an __init__.py must be in the list."""
    import pathlib
    import tomllib

    repo = pathlib.Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(repo).parts) for p in (repo / "prjax").rglob("__init__.py")}
    assert set(cfg["packages"]) == found | {"prjax.pretrained"}
    assert cfg["package-dir"] == {"prjax.pretrained": "pretrained"}
