"""prjax/__init__.py: the XLA:CPU flag defaults set at import; the package's layers (docs/design.md): no
library module imports the command layer, python -m prjax.<name> is a shim of the one entry point, no
function over 80 lines."""
import ast
import importlib.metadata
import importlib.util
import os
import pathlib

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


# ------------------------------------------------------------------ the layers (docs/design.md)
PKG = pathlib.Path(prjax.__file__).parent
COMMANDS = ("train", "predict", "export", "study", "robustness", "ship")     # python -m prjax.<name>


def _imports(path: pathlib.Path) -> set[str]:
    """Every module ``path`` imports, at any depth (a function body or an ``if __name__`` block too)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def test_no_library_module_imports_the_command_layer():
    library = [p for p in PKG.rglob("*.py") if "tools" not in p.relative_to(PKG).parts and p.name != "__main__.py"]
    assert len(library) > 30
    bad = {str(p.relative_to(PKG)): sorted(m for m in _imports(p) if m.startswith("prjax.tools"))
           for p in library}
    assert not {k: v for k, v in bad.items() if v}, bad


@pytest.mark.parametrize("name", COMMANDS)
def test_python_dash_m_is_a_shim_of_the_one_entry_point(name):
    """``python -m prjax.<name>`` runs prjax/<name>/__main__.py, which only calls prjax.tools.<name>.main."""
    shim = PKG / name / "__main__.py"
    assert shim.is_file(), shim
    tree = ast.parse(shim.read_text())
    assert f"prjax.tools.{name}.main" in _imports(shim)
    assert len([n for n in tree.body if not isinstance(n, (ast.Import, ast.ImportFrom, ast.Expr))]) == 0
    assert importlib.util.find_spec(f"prjax.tools.{name}") is not None


def _code_lines(node) -> int:
    """Lines of a function from its ``def`` to its end, without its docstring."""
    n = node.end_lineno - node.lineno + 1
    if ast.get_docstring(node, clean=False) is not None:
        n -= node.body[0].end_lineno - node.body[0].lineno + 1
    return n


def test_no_function_is_longer_than_80_lines():
    """docs/design.md: a long job is a sequence of named steps (the commented schema base_config excepted)."""
    long = []
    for p in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name != "base_config":
                n = _code_lines(node)
                if n > 80:
                    long.append(f"{p.relative_to(PKG)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_pyproject_lists_every_package():
    """pyproject.toml lists the packages (a package-dir mapping puts pretrained/ in as prjax.pretrained, which a
    packages.find result cannot take): every folder of prjax/ with an __init__.py must be in the list."""
    import pathlib
    import tomllib

    repo = pathlib.Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(repo).parts) for p in (repo / "prjax").rglob("__init__.py")}
    assert set(cfg["packages"]) == found | {"prjax.pretrained", "prjax.configs"}
    assert cfg["package-dir"] == {"prjax.pretrained": "pretrained", "prjax.configs": "configs"}


def test_no_submodule_imports_its_own_package():
    """docs/design.md: a package's __init__ re-exports its modules' names; a module of such a package importing a
    name from the package itself (``from prjax.export import ...`` in prjax/export/host.py) would run back up."""
    bad = {}
    for init in PKG.rglob("*/__init__.py"):            # the sub-packages (prjax itself is no re-exporter)
        package = ".".join(("prjax",) + init.parent.relative_to(PKG).parts)
        if not any(m.startswith(package + ".") for m in _imports(init)):
            continue                                    # defines its own names (prjax.data's batch keys)
        for p in init.parent.glob("*.py"):
            if p.name in ("__init__.py", "__main__.py"):
                continue
            tree = ast.parse(p.read_text())
            modules = {q.stem for q in init.parent.iterdir() if q.suffix == ".py" or (q / "__init__.py").is_file()}
            hits = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == package
                    and any(a.name not in modules for a in n.names)]       # a sibling module is fine, a name not
            if hits:
                bad[str(p.relative_to(PKG))] = hits
    assert not bad, bad


def test_no_module_is_over_800_lines():
    """Issue 29, item 3: a module that grows past 800 lines is split by job."""
    big = {str(p.relative_to(PKG)): n for p in PKG.rglob("*.py") if (n := len(p.read_text().splitlines())) > 800}
    assert not big, big


@pytest.mark.parametrize("package", ["export", "checkpoint"])
def test_the_split_packages_only_re_export(package):
    """Issue 29, item 3: prjax/export/__init__.py and prjax/checkpoint/__init__.py only re-export the names of their
    modules (no code of their own), and every name they export exists."""
    import importlib

    tree = ast.parse((PKG / package / "__init__.py").read_text())
    assert all(isinstance(n, (ast.Expr, ast.ImportFrom, ast.Import, ast.Assign)) for n in tree.body)
    assert {n.targets[0].id for n in tree.body if isinstance(n, ast.Assign)} == {"__all__"}
    mod = importlib.import_module(f"prjax.{package}")
    assert all(hasattr(mod, name) for name in mod.__all__)


@pytest.mark.parametrize("name", ["train", "ship"])
def test_python_dash_m_runs_train_and_ship(name):
    """Issue 53, item 15: ``python -m prjax.train`` / ``prjax.ship`` run their commands, as the other tools do
    (``--help``: the command's own usage line), and ``from prjax.train import ...`` still works beside it."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", f"prjax.{name}", "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"usage: {'train.py' if name == 'train' else 'python -m prjax.ship'} ")
    r = subprocess.run([sys.executable, "-c", "from prjax.train import train_and_evaluate, fmt_time; print('ok')"],
                       capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "ok", r.stderr[-2000:]
