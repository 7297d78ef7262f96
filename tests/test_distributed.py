"""Multi-process training (jax.distributed) on this one machine: two processes on 127.0.0.1
with JAX's CPU collectives (gloo), one CPU device each.

* sharding mode, stand-in model: after 2 steps, and after a restart of both processes that
  resumes from the step-2 checkpoint and runs to step 4, the two processes hold identical
  parameters, equal (1e-5) to a single-process run on the same global batches; the
  train.jsonl written by process 0 alone matches the single-process losses.
* pmap mode, stand-in model: per-device BatchNorm over 2 processes x 1 device equals a
  1-process 2-device pmap run whose device i gets the rows process i reads.
* the real PR-Net through the ``train.py`` command line (--coordinator_address ...):
  both processes finish, process 0 alone wrote the logs, the checkpoint is there.

Every process runs under a subprocess timeout and is killed in a ``finally``.
The workers are tests/distributed_worker.py (train_and_evaluate) and train.py.
"""
import json
import os
import pathlib
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
WORKER = REPO / "tests" / "distributed_worker.py"
CACHE = os.environ.get("PRJAX_JAX_CACHE", str(REPO / ".jax_cache"))
TIMEOUT = 240          # seconds for one group of processes (they normally take 20-60 s)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def base_env(devices: int = 1) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PRJAX_COORDINATOR", "PRJAX_NUM_PROC", "PRJAX_PROCESS", "PRJAX_DISTRIBUTED",
                                "JAX_COORDINATOR", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"))}
    env.update(JAX_PLATFORMS="cpu", PRJAX_JAX_CACHE=CACHE, PYTHONUNBUFFERED="1")
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}" if devices > 1 else ""
    return env


def dist_env(port: int, pid: int, nproc: int = 2) -> dict:
    return dict(base_env(), PRJAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                PRJAX_NUM_PROCESSES=str(nproc), PRJAX_PROCESS_ID=str(pid))


def worker_cmd(**args) -> list[str]:
    args.setdefault("cache", CACHE)
    args.setdefault("dump_after", TIMEOUT - 20)   # a hung worker prints its stack before the kill
    return [sys.executable, str(WORKER), json.dumps(args)]


def run_group(jobs, logdir: pathlib.Path, timeout: float = TIMEOUT) -> list[str]:
    """Start every ``(name, argv, env)`` at once, wait for all (bounded), return their logs.

    All processes are killed in the end, whatever happens; a non-zero exit or a timeout
    fails the test with the tail of every log.
    """
    procs, logs = [], []
    try:
        for name, argv, env in jobs:
            path = logdir / f"{name}.log"
            f = open(path, "w")
            procs.append((name, subprocess.Popen(argv, env=env, stdout=f, stderr=subprocess.STDOUT,
                                                 cwd=logdir), f, path))
        deadline = time.time() + timeout
        for name, p, _, _ in procs:
            try:
                p.wait(timeout=max(1.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                pass
    finally:
        for _, p, f, _ in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
            f.close()
    logs = [path.read_text() for _, _, _, path in procs]
    bad = [(name, p.returncode) for name, p, _, _ in procs if p.returncode != 0]
    if bad:
        tails = "\n".join(f"===== {name} =====\n{log[-4000:]}" for (name, *_), log in zip(procs, logs))
        pytest.fail(f"processes failed or timed out {bad} (timeout {timeout}s):\n{tails}")
    return logs


def summary_of(log: str) -> dict:
    lines = [l for l in log.splitlines() if l.startswith("WORKER-SUMMARY ")]
    assert lines, log[-3000:]
    return json.loads(lines[-1][len("WORKER-SUMMARY "):])


def load_states(path) -> dict:
    """{step: {leaf path: array}} from a worker's npz."""
    out: dict = {}
    with np.load(path) as z:
        for key in z.files:
            step, leaf = key.split("|", 1)
            out.setdefault(int(step), {})[leaf] = z[key]
    return out


def read_jsonl(path) -> list[dict]:
    return [json.loads(l) for l in pathlib.Path(path).read_text().splitlines() if l.strip()]


def assert_same(a: dict, b: dict, what: str, rtol: float, atol: float):
    assert sorted(a) == sorted(b), what
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=atol, err_msg=f"{what} {k}")


# ------------------------------------------------------------------------------ tests
def test_distributed_arguments_from_config_and_environment(monkeypatch):
    """What asks for a multi-process run, and where address / count / id come from."""
    from prjax import train as train_lib
    from prjax.config import base_config

    for k in ("PRJAX_DISTRIBUTED", *train_lib.ENV_COORDINATOR, *train_lib.ENV_NUM_PROCESSES,
              *train_lib.ENV_PROCESS_ID):
        monkeypatch.delenv(k, raising=False)
    c = base_config()
    assert train_lib.distributed_arguments(c) is None                 # single process
    monkeypatch.setenv("PRJAX_DISTRIBUTED", "1")
    assert train_lib.distributed_arguments(c) == {}                   # JAX auto-detects the cluster
    monkeypatch.delenv("PRJAX_DISTRIBUTED")
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "4")
    monkeypatch.setenv("PRJAX_PROCESS_ID", "3")
    assert train_lib.distributed_arguments(c) == {
        "coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    c.distributed.enabled = True                                      # the config wins over the env
    c.distributed.coordinator_address = "host0:99"
    c.distributed.process_id = 0
    assert train_lib.distributed_arguments(c) == {
        "coordinator_address": "host0:99", "num_processes": 4, "process_id": 0}
    c.distributed.process_id = 4
    with pytest.raises(ValueError, match="process_id=4 must be < .*num_processes=4"):
        train_lib.distributed_arguments(c)


@pytest.mark.slow(reason="two training processes, then a resume")
def test_two_processes_equal_one_process_and_resume(tmp_path):
    """sharding mode (global BatchNorm statistics): 2 processes x 1 device == 1 process x 1 device
    on the same global batches, after 2 steps and after both processes restart and resume to 4."""
    ref_dir, dist_dir = tmp_path / "ref", tmp_path / "dist"
    port = free_port()
    common = dict(parallel="sharding", model="small")
    # the single-process reference (4 steps) runs beside the first multi-process leg (2 steps)
    logs = run_group([
        ("ref", worker_cmd(workdir=str(ref_dir), out=str(tmp_path / "ref.npz"), max_steps=4, **common),
         base_env()),
        *[(f"leg1_p{i}", worker_cmd(workdir=str(dist_dir), out=str(tmp_path / f"leg1_p{i}.npz"), max_steps=2,
                                    **common), dist_env(port, i)) for i in range(2)],
    ], tmp_path)
    ref_sum, s0, s1 = map(summary_of, logs)
    assert ref_sum["process_count"] == 1 and ref_sum["device_count"] == 1
    assert [s0["process_index"], s1["process_index"]] == [0, 1]
    assert s0["process_count"] == s1["process_count"] == 2 and s0["device_count"] == 2
    assert s0["step"] == s1["step"] == 2 and s0["resumed_from"] is None
    assert "prjax train:" in logs[1] and "prjax train:" not in logs[2]   # process 1 prints nothing
    assert (dist_dir / "checkpoints" / "2").is_dir()

    # leg 2: restart both processes on the same workdir -> resume from step 2, run to step 4
    port = free_port()
    logs2 = run_group([(f"leg2_p{i}", worker_cmd(workdir=str(dist_dir), out=str(tmp_path / f"leg2_p{i}.npz"),
                                                 max_steps=4, **common), dist_env(port, i)) for i in range(2)],
                      tmp_path)
    t0, t1 = map(summary_of, logs2)
    assert t0["resumed_from"] == t1["resumed_from"] == 2 and t0["step"] == t1["step"] == 4

    ref = load_states(tmp_path / "ref.npz")
    leg1 = [load_states(tmp_path / f"leg1_p{i}.npz") for i in range(2)]
    leg2 = [load_states(tmp_path / f"leg2_p{i}.npz") for i in range(2)]
    assert 2 in ref and 4 in ref and 2 in leg1[0] and 4 in leg2[0]
    for step, states in ((2, leg1), (4, leg2)):
        # the processes hold the same replicated state ...
        assert_same(states[0][step], states[1][step], f"process 0 vs 1, step {step}", rtol=0, atol=0)
        # ... which is the single-process state on the same global batches
        assert_same(states[0][step], ref[step], f"2 processes vs 1, step {step}", rtol=1e-5, atol=1e-6)

    # process 0 alone wrote the logs: every step once, losses equal to the single-process run
    got = read_jsonl(dist_dir / "train.jsonl")
    want = {r["step"]: r["loss"] for r in read_jsonl(ref_dir / "train.jsonl")}
    assert [r["step"] for r in got] == [1, 2, 3, 4]
    for r in got:
        assert r["loss"] == pytest.approx(want[r["step"]], rel=1e-5), r["step"]
    assert [r["step"] for r in read_jsonl(dist_dir / "val.jsonl")] == [2, 4]
    from prjax.checkpoint import finished_steps
    assert finished_steps(dist_dir / "checkpoints") == [2, 4]
    assert json.loads((dist_dir / "config.json").read_text())["batch_size"] == 4


@pytest.mark.slow(reason="two processes")
def test_two_processes_pmap_per_device_batchnorm(tmp_path):
    """pmap mode: 2 processes x 1 device (BatchNorm statistics per device, pmean over both
    processes) == 1 process x 2 devices where device i gets process i's rows."""
    port = free_port()
    common = dict(parallel="pmap", model="small", max_steps=3)
    logs = run_group([
        ("ref2dev", worker_cmd(workdir=str(tmp_path / "ref"), out=str(tmp_path / "ref.npz"), concat_shards=2,
                               **common), base_env(devices=2)),
        *[(f"p{i}", worker_cmd(workdir=str(tmp_path / "dist"), out=str(tmp_path / f"p{i}.npz"), **common),
           dist_env(port, i)) for i in range(2)],
    ], tmp_path)
    r, s0, s1 = map(summary_of, logs)
    assert r["process_count"] == 1 and r["local_device_count"] == 2
    assert s0["process_count"] == 2 and s0["local_device_count"] == 1 and s0["step"] == s1["step"] == 3
    ref = load_states(tmp_path / "ref.npz")[3]
    p0, p1 = (load_states(tmp_path / f"p{i}.npz")[3] for i in range(2))
    assert_same(p0, p1, "process 0 vs 1", rtol=0, atol=0)
    assert_same(p0, ref, "2 processes vs 2 local devices", rtol=1e-5, atol=1e-6)
    assert s0["loss"] == pytest.approx(r["loss"], rel=1e-5)


@pytest.mark.slow(reason="the full network in two processes")
def test_real_network_two_processes_command_line(tmp_path):
    """The full PR-Net (tiny config) in two processes started by ``train.py --coordinator_address
    ... --num_processes 2 --process_id i``: both finish; process 0 alone wrote the logs."""
    port = free_port()
    workdir = tmp_path / "run"
    argv = [sys.executable, str(REPO / "train.py"), "--config", str(REPO / "configs" / "synthetic_tiny.py"),
            "--workdir", str(workdir), "--config.data.height=32", "--config.data.width=32",
            "--config.data.num_sparse=40", "--config.data.train_size=16", "--config.data.val_size=4",
            "--config.max_steps=3", "--config.num_val_pictures=1", "--config.progress_bar=False",
            "--config.log_every_steps=1", "--coordinator_address", f"127.0.0.1:{port}", "--num_processes", "2"]
    logs = run_group([(f"cli_p{i}", argv + ["--process_id", str(i)], base_env()) for i in range(2)], tmp_path,
                     timeout=TIMEOUT + 60)
    assert "2 process(es)" in logs[0] and "done: 3 steps" in logs[0], logs[0][-3000:]
    assert "train step" not in logs[1] and "done:" not in logs[1], logs[1][-3000:]
    train = read_jsonl(workdir / "train.jsonl")
    assert [r["step"] for r in train] == [1, 2, 3]              # written once, not once per process
    assert all(np.isfinite(r["loss"]) for r in train)
    assert [r["step"] for r in read_jsonl(workdir / "val.jsonl")] == [3]
    assert (workdir / "checkpoints" / "3" / "state").is_dir()
    assert (workdir / "plots" / "train.png").is_file()


# ------------------------------------------------------------------ start-up faults (issue 53, items 9-10)
def _join(port: int, pid: int, *extra) -> list[str]:
    """train.py as process ``pid`` of 2 of a run whose coordinator is 127.0.0.1:``port``."""
    return [sys.executable, str(REPO / "train.py"), "--coordinator_address", f"127.0.0.1:{port}", "--num_processes",
            "2", "--process_id", str(pid), "--workdir", "w", "--config.data.height=32", "--config.data.width=48",
            *extra]


def _one_error_line(stderr: str) -> str:
    lines = [l for l in stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr[-3000:]
    return lines[0]


def test_a_coordinator_port_in_use_is_one_line(tmp_path):
    """Item 9: process 0 checks the coordinator's port first: taken, it says so in one line naming the port (exit
    2), where JAX failed with a trace (exit 1) or a segmentation fault."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run(_join(port, 0), cwd=tmp_path, env=base_env(), capture_output=True, text=True,
                           timeout=TIMEOUT)
    line = _one_error_line(r.stderr)
    assert r.returncode == 2, r.stderr[-3000:]
    assert line.startswith(f"error: process 0 cannot start the coordinator at 127.0.0.1:{port}: port {port} is in "
                           "use"), line
    assert not (tmp_path / "w").exists()


def test_waiting_for_the_coordinator_is_bounded_and_stops_on_sigterm(tmp_path):
    """Item 10: process 1 with no coordinator, and process 0 with no process 1, wait --coordinator_timeout seconds
    (said when the wait starts), then end in one line naming the address (exit 2), where JAX waited 5 minutes,
    ignored SIGTERM and aborted in C++ (exit 134); SIGTERM during the wait ends it at once (143, one line)."""
    import signal
    port = free_port()
    for pid, says in ((1, f"process 1 of 2 could not reach the coordinator at 127.0.0.1:{port} within 2 s "
                          "(--coordinator_timeout)"),
                      (0, f"process 0 of 2: not every process joined the coordinator at 127.0.0.1:{port} within 2 s")):
        t0 = time.time()
        r = subprocess.run(_join(port, pid, "--coordinator_timeout", "2"), cwd=tmp_path, env=base_env(),
                           capture_output=True, text=True, timeout=TIMEOUT)
        assert r.returncode == 2 and _one_error_line(r.stderr).startswith(f"error: {says}"), r.stderr[-3000:]
        assert f"waiting up to 2 s (--coordinator_timeout)" in r.stdout and time.time() - t0 < TIMEOUT / 2
    p = subprocess.Popen(_join(port, 1, "--coordinator_timeout", "200"), cwd=tmp_path, env=base_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stdout:
            if "joining the coordinator" in line:
                break
        time.sleep(1)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 143, err[-3000:]
    assert _one_error_line(err) == (f"error: SIGTERM while process 1 of 2 waited for the coordinator at "
                                    f"127.0.0.1:{port}: stopped before training")
