"""prjax/export/jax_format.py: jax.export round trip (symbolic batch, weights as an argument), reloaded in a
fresh process without the model code, equal to model.apply; CLI errors.

Compile budget: the reference is the session's cached 32x48 batch-1 forward pass
(prjax.readout.inference_fn, shared with tests/test_evaluate.py); the reloaded function
compiles once in the subprocess (at batch 3, to exercise the symbolic batch).
"""
import json
import pathlib
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from prjax import checkpoint as ckpt_lib
from prjax import export as export_lib
from prjax.readout import inference_fn
from prjax.tools import export as export_cli
from conftest import TINY_H, TINY_W, call_main

REPO = pathlib.Path(__file__).resolve().parents[1]




def run_main(argv, capsys):
    return call_main(export_cli.main, argv, capsys)


def inputs(b, h, w, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.random((b, h, w, 3), dtype=np.float32)
    gt = rng.uniform(0.5, 9.0, (b, h, w, 1)).astype(np.float32)
    sparse = np.where(rng.random((b, h, w, 1)) < 0.02, gt, 0).astype(np.float32)
    return rgb, sparse


@pytest.mark.slow(reason="exports and runs the graph in a new Python process")
def test_export_round_trip_without_model_code(tiny_workdir, tmp_path, capsys):
    pytest.importorskip("flatbuffers", reason="jax.export serialisation needs the 'flatbuffers' package")
    path = tmp_path / "model.jaxexport"
    code, stdout, err = run_main(["--checkpoint", tiny_workdir, "--out", path, "--height", TINY_H,
                                  "--width", TINY_W], capsys)
    assert code == 0, err
    assert "batch symbolic" in stdout
    with zipfile.ZipFile(path) as z:
        assert sorted(z.namelist()) == ["exported.bin", "metadata.json", "weights.npz"]
        meta = json.loads(z.read("metadata.json"))
    assert meta["format"] == "prjax-jaxexport" and (meta["height"], meta["width"]) == (TINY_H, TINY_W)
    assert meta["num_planes"] == 8 and meta["plane_setup"] == "UR" and meta["model"] == "prnet"
    assert meta["config"]["model"]["num_planes"] == 8 and meta["step"] == 2
    assert meta["inputs"]["rgb"][:4] == ["b", TINY_H, TINY_W, 3]

    rgb, sparse = inputs(3, TINY_H, TINY_W)
    np.save(tmp_path / "rgb.npy", rgb)
    np.save(tmp_path / "sparse.npy", sparse)
    script = textwrap.dedent(f"""
        import io, json, sys, zipfile
        import numpy as np
        import jax
        jax.config.update("jax_compilation_cache_dir", {str(REPO / '.jax_cache')!r})
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
        with zipfile.ZipFile({str(path)!r}) as z:
            meta = json.loads(z.read("metadata.json"))
            exp = jax.export.deserialize(bytearray(z.read("exported.bin")))
            npz = np.load(io.BytesIO(z.read("weights.npz")))
            weights = [npz[f"w{{i:05d}}"] for i in range(len(npz.files))]
        assert str(exp.in_avals[-1].shape[0]) == "b", exp.in_avals[-1]
        out = exp.call(weights, np.load({str(tmp_path / 'rgb.npy')!r}), np.load({str(tmp_path / 'sparse.npy')!r}))
        np.save({str(tmp_path / 'depth.npy')!r}, np.asarray(out["depth"]))
        np.save({str(tmp_path / 'planes.npy')!r}, np.asarray(out["planes"]))
        bad = [m for m in sys.modules if m.startswith(("flax", "prjax", "optax", "orbax"))]
        assert not bad, bad
        print("ok", sorted(out))
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ok ['confidence', 'depth', 'plane_index', 'planes']" in r.stdout

    # reference: model.apply through the jit-compiled forward pass, one frame at a time
    ck = ckpt_lib.load_checkpoint(tiny_workdir)
    fn = inference_fn(ck.config.model)
    ref = [fn(ck.variables, rgb[i:i + 1], sparse[i:i + 1]) for i in range(3)]
    depth = np.load(tmp_path / "depth.npy")
    assert depth.shape == (3, TINY_H, TINY_W, 1)
    np.testing.assert_allclose(depth, np.concatenate([np.asarray(o["depth"]) for o in ref]), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.load(tmp_path / "planes.npy"),
                               np.concatenate([np.asarray(o["planes"]) for o in ref]), rtol=1e-6)

    # the helper loader (this module imports no prjax model code) refuses other sizes clearly
    m = export_lib.load_exported(path)
    assert m.metadata["step"] == 2
    with pytest.raises(ValueError, match="export again with --height/--width"):
        m(np.zeros((1, 32, 32, 3), np.float32), np.zeros((1, 32, 32, 1), np.float32))


def test_export_bad_input(tmp_path, capsys):
    code, _, err = run_main(["--checkpoint", tmp_path / "missing", "--out", tmp_path / "m.jaxexport",
                             "--height", 32, "--width", 32], capsys)
    assert code == 2 and "checkpoint not found" in err
    (tmp_path / "junk.jaxexport").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a prjax export"):
        export_lib.load_exported(tmp_path / "junk.jaxexport")
    with pytest.raises(FileNotFoundError):
        export_lib.load_exported(tmp_path / "none.jaxexport")


@pytest.mark.slow(reason="compiles an export at a second size")
def test_export_bad_size(tiny_workdir, tmp_path, capsys):
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--out", tmp_path / "m.jaxexport",
                             "--height", 0, "--width", 32], capsys)
    assert code == 2 and "must be positive" in err


class _FakeExported:
    """Stands in for a jax.export.Exported: save_exported only serialises it."""

    def serialize(self):
        return b"\0" * 1000


def test_failed_export_leaves_no_tmp_file(tmp_path, monkeypatch):
    from prjax.errors import OutputError, UsageError

    weights, meta = [np.zeros((100, 100), np.float32)], {"format": export_lib.FORMAT}
    # --out names an existing folder: refused before anything is written (issue 22, item 2)
    (tmp_path / "m.jaxexport").mkdir()
    (tmp_path / "m.jaxexport" / "x").write_text("x")
    with pytest.raises(UsageError, match="is a folder: give the export's file name"):
        export_lib.save_exported(tmp_path / "m.jaxexport", _FakeExported(), weights, meta)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.jaxexport"]

    # the disk fills up half-way through the archive, or the user presses Ctrl-C
    real_writestr = zipfile.ZipFile.writestr
    for exc in (OSError(28, "No space left on device"), KeyboardInterrupt()):
        def failing_writestr(self, name, data, *a, exc=exc, **k):
            if name == "weights.npz":
                raise exc
            return real_writestr(self, name, data, *a, **k)
        monkeypatch.setattr(zipfile.ZipFile, "writestr", failing_writestr)
        with pytest.raises((OutputError, KeyboardInterrupt)):
            export_lib.save_exported(tmp_path / "out" / "n.jaxexport", _FakeExported(), weights, meta)
        assert list((tmp_path / "out").iterdir()) == []
    monkeypatch.undo()
    p = export_lib.save_exported(tmp_path / "out" / "n.jaxexport", _FakeExported(), weights, meta)
    assert sorted(x.name for x in p.parent.iterdir()) == ["n.jaxexport"]


def test_out_is_never_a_users_file_a_folder_or_under_a_file(tmp_path, capsys):
    """Issue 22, item 2: --out mydoc.txt replaced a user's file; a folder and a path under a file gave
    errno messages naming an internal .tmp file. All three are one line, before the network is loaded
    (the checkpoint here does not exist); an earlier export is replaced without --overwrite."""
    doc = tmp_path / "mydoc.txt"
    doc.write_text("my notes")
    (tmp_path / "folder").mkdir()
    args = ["--checkpoint", tmp_path / "no_such_run", "--height", 32, "--width", 32]
    for out, message in ((doc, f"--out {doc} exists and is not a prjax export: pass --overwrite"),
                         (tmp_path / "folder", f"--out {tmp_path / 'folder'} is a folder"),
                         (doc / "m.jaxexport", f"--out {doc / 'm.jaxexport'}: {doc} is a file, not a directory"),
                         (doc / "sub" / "m.jaxexport", f"--out {doc / 'sub' / 'm.jaxexport'}: {doc} is a file")):
        code, _, err = run_main(args + ["--out", out], capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {message}"), err
    assert doc.read_text() == "my notes"
    code, _, err = run_main(args + ["--out", doc, "--overwrite"], capsys)      # allowed: fails on the checkpoint
    assert code == 2 and "checkpoint not found" in err
    weights, meta = [np.zeros((4,), np.float32)], {"format": export_lib.FORMAT}
    p = export_lib.save_exported(tmp_path / "m.jaxexport", _FakeExported(), weights, meta)
    assert export_lib.is_export(p) and not export_lib.is_export(doc)
    export_lib.save_exported(p, _FakeExported(), weights, meta)                  # an earlier export: replaced


@pytest.mark.parametrize("fmt,name", [("onnx", "model.onnx"), ("jaxexport", "model.jaxexport")])
def test_a_folder_out_suggests_the_formats_file_name(tmp_path, capsys, fmt, name):
    """Issue 30: export --format onnx --out <folder> suggested a .jaxexport name."""
    (tmp_path / "folder").mkdir()
    code, _, err = run_main(["--checkpoint", tmp_path / "no_such_run", "--height", 32, "--width", 32, "--format", fmt,
                             "--out", tmp_path / "folder"], capsys)
    assert code == 2 and err == (f"error: --out {tmp_path / 'folder'} is a folder: give the export's file name, e.g. "
                                 f"{tmp_path / 'folder' / name}\n"), err


@pytest.mark.parametrize("fields", [dict(inference_scales=(0.75, 1.25)), dict(inference_flat_spread=0.2)],
                         ids=["scales", "flat_spread"])
def test_the_multisize_readout_is_refused_by_both_formats_with_the_override(fields):
    """model.inference_scales / inference_flat_spread run the network several times on the host: neither a
    jax.export file nor an ONNX graph holds them, and the one-line error names the overrides that drop them."""
    import types

    from prjax.config import base_config
    from prjax.errors import UsageError

    cfg = base_config()
    for k, v in fields.items():
        cfg.model[k] = v
    ck = types.SimpleNamespace(variables={}, model=None, config=cfg)
    for call in (lambda: export_lib.export_checkpoint(ck, 64, 96), lambda: export_lib.onnx_spec(cfg.model, 64, 96)):
        with pytest.raises(UsageError, match=r"--config.model.inference_scales='\(\)' "
                                             r"--config.model.inference_flat_spread=0") as e:
            call()
        assert f"model.{next(iter(fields))}=" in str(e.value) and "\n" not in str(e.value)
