"""Multi-process (multi-host) training: which ``jax.distributed.initialize`` arguments a run asks for (the
config, ``PRJAX_*`` / ``JAX_*`` environment variables, JAX's cluster auto-detection) and the call itself,
before anything touches a device.

The start-up fails in one line (:class:`~prjax.errors.CoordinatorError`), never in JAX's C++ abort: process 0
checks that the coordinator's port is free before starting it (:func:`check_coordinator_port`), and every process
waits for the coordinator and the others at most ``distributed.coordinator_timeout`` seconds (``--coordinator_timeout``,
said when the wait starts), with SIGINT / SIGTERM honoured during the wait (JAX's own wait blocks in C++, where
no Python signal handler runs: it runs in a thread, given a longer timeout, while this one waits)."""
from __future__ import annotations

import errno
import logging
import math
import os
import signal
import socket
import threading
import time

import jax

from prjax.errors import ConfigError, CoordinatorError

__all__ = ["ENV_COORDINATOR", "ENV_ENABLE", "ENV_NUM_PROCESSES", "ENV_PROCESS_ID", "check_coordinator_port",
           "distributed_arguments", "maybe_initialize_distributed"]

log = logging.getLogger("prjax.train")

# Environment variables read by :func:`maybe_initialize_distributed` (first found wins).
ENV_COORDINATOR = ("PRJAX_COORDINATOR_ADDRESS", "JAX_COORDINATOR_ADDRESS")

ENV_NUM_PROCESSES = ("PRJAX_NUM_PROCESSES", "JAX_NUM_PROCESSES")

ENV_PROCESS_ID = ("PRJAX_PROCESS_ID", "JAX_PROCESS_ID")

ENV_ENABLE = "PRJAX_DISTRIBUTED"         # "1": join a multi-process run, JAX auto-detects the cluster


def _env(names, default=""):
    for n in names:
        v = os.environ.get(n, "").strip()
        if v:
            return v
    return default


def distributed_arguments(config) -> dict | None:
    """The ``jax.distributed.initialize`` keyword arguments this run asks for, or ``None`` (one process).

    A multi-process run is requested by ``config.distributed.enabled``, by
    ``PRJAX_DISTRIBUTED=1``, or by a coordinator address in the environment
    (``PRJAX_COORDINATOR_ADDRESS`` or JAX's own ``JAX_COORDINATOR_ADDRESS``).
    Each of address, process count and process id comes from the config when
    set (non-empty / > 0 / >= 0), else from ``PRJAX_*`` / ``JAX_*`` variables
    (``*_COORDINATOR_ADDRESS``, ``*_NUM_PROCESSES``, ``*_PROCESS_ID``); what
    is still missing is left to JAX's cluster auto-detection (SLURM, Open MPI,
    Cloud TPU, Kubernetes...), so ``{}`` means "auto-detect everything".
    """
    dcfg = config.distributed
    flag = os.environ.get(ENV_ENABLE, "").strip().lower()
    if flag in ("0", "false", "no", "off") and not dcfg.enabled:
        return None
    if not (dcfg.enabled or flag in ("1", "true", "yes", "on") or _env(ENV_COORDINATOR)):
        return None
    try:
        addr = dcfg.coordinator_address or _env(ENV_COORDINATOR)
        nproc = int(dcfg.num_processes) if dcfg.num_processes > 0 else int(_env(ENV_NUM_PROCESSES, "0"))
        pid = int(dcfg.process_id) if dcfg.process_id >= 0 else int(_env(ENV_PROCESS_ID, "-1"))
    except ValueError as e:
        raise ConfigError(f"bad {'/'.join(ENV_NUM_PROCESSES + ENV_PROCESS_ID)} environment value: {e}") from e
    kwargs = {}
    if addr:
        kwargs["coordinator_address"] = addr
    if nproc > 0:
        kwargs["num_processes"] = nproc
    if pid >= 0:
        kwargs["process_id"] = pid
    if nproc > 0 and pid >= nproc:
        raise ConfigError(f"distributed.process_id={pid} must be < distributed.num_processes={nproc}")
    return kwargs


def maybe_initialize_distributed(config) -> bool:
    """``jax.distributed.initialize`` for multi-process runs; must run before devices are touched.

    Does nothing for a single-process run (see :func:`distributed_arguments`
    for what asks for a multi-process one) or when JAX's distributed runtime
    is already up. Returns whether this process is part of a multi-process run. A port in use, a wait past
    ``distributed.coordinator_timeout`` or a signal during it: :class:`~prjax.errors.CoordinatorError` (see the
    module docstring; outside the command line, JAX's thread then aborts the process after another
    :data:`JAX_MARGIN_S` seconds).
    """
    kwargs = distributed_arguments(config)
    if kwargs is None:
        return jax.distributed.is_initialized()
    if jax.distributed.is_initialized():
        return True
    from jax._src import xla_bridge  # noqa: PLC0415

    if xla_bridge.backends_are_initialized():
        raise RuntimeError(
            "a multi-process run was requested, but JAX's devices were already used in this process; "
            "maybe_initialize_distributed() (jax.distributed.initialize) must run before anything touches "
            "a device (jax.devices(), an array, a jit call)")
    timeout = float(config.distributed.coordinator_timeout)
    if not timeout > 0:
        raise ConfigError(f"distributed.coordinator_timeout={timeout:g}: need > 0 seconds (--coordinator_timeout)")
    if "coordinator_address" in kwargs and kwargs.get("process_id") == 0:
        check_coordinator_port(kwargs["coordinator_address"])
    log.info("jax.distributed.initialize(%s)", kwargs)
    _initialize_bounded(kwargs, timeout)
    return True


JAX_MARGIN_S = 30     # JAX's own timeout exceeds ours by this much, so that its C++ abort never comes first


def _host_port(address: str, what: str = "distributed.coordinator_address") -> tuple[str, int]:
    host, sep, port = address.strip().rpartition(":")
    if not (sep and port.isdigit() and 0 < int(port) < 65536):
        raise ConfigError(f"{what}={address!r}: need host:port (--coordinator_address 10.0.0.1:1234)")
    return host.strip("[]"), int(port)


def check_coordinator_port(address: str) -> None:
    """Process 0, before it starts the coordinator: JAX will listen on the port of ``address`` on every interface
    (``[::]:port``; ``JAX_COORDINATOR_BIND_ADDRESS`` when set): refuse a port something listens on already, in
    one :class:`CoordinatorError` line (JAX itself fails with a trace, or a segmentation fault)."""
    host, port = _host_port(address)
    bind = os.environ.get("JAX_COORDINATOR_BIND_ADDRESS", "").strip()
    bhost = _host_port(bind, "JAX_COORDINATOR_BIND_ADDRESS")[0] if bind else ""
    try:
        if bhost:
            srv = socket.create_server((bhost, port))
        elif socket.has_dualstack_ipv6():
            srv = socket.create_server(("::", port), family=socket.AF_INET6, dualstack_ipv6=True)
        else:
            srv = socket.create_server(("", port))
    except OSError as e:
        why = ("is in use (another run's coordinator, or another program, listens on it)"
               if e.errno == errno.EADDRINUSE else f"cannot be listened on ({e.strerror or e})")
        with socket.socket() as s:
            s.bind(("", 0))
            free = s.getsockname()[1]
        raise CoordinatorError(f"process 0 cannot start the coordinator at {address}: port {port} {why}; stop that "
                               f"program or give every process another port (e.g. --coordinator_address "
                               f"{host or 'HOST'}:{free}, free now)") from None
    srv.close()


def _reachable(address: str) -> bool:
    try:
        with socket.create_connection(_host_port(address), timeout=2):
            return True
    except (OSError, ConfigError):
        return False


def _initialize_bounded(kwargs: dict, timeout: float) -> None:
    """``jax.distributed.initialize(**kwargs)`` in a thread, waited for at most ``timeout`` seconds (said first);
    a timeout, SIGINT / SIGTERM (a ``KeyboardInterrupt`` here) or the coordinator's port taken meanwhile: one
    :class:`CoordinatorError` (``exit_now``: the thread stays blocked in C++)."""
    addr = kwargs.get("coordinator_address", "the auto-detected address")
    n = kwargs.get("num_processes")
    who = f"process {kwargs.get('process_id', '?')}" + (f" of {n}" if n else "")
    outcome: dict = {}

    def start():
        try:
            jax.distributed.initialize(**kwargs, initialization_timeout=int(math.ceil(timeout)) + JAX_MARGIN_S)
        except Exception as e:  # noqa: BLE001 -- handed to the waiting thread
            outcome["error"] = e

    print(f"[prjax] {who}: joining the coordinator at {addr}, waiting up to {timeout:g} s "
          "(--coordinator_timeout)", flush=True)
    thread = threading.Thread(target=start, name="prjax-jax-distributed-initialize", daemon=True)
    deadline = time.monotonic() + timeout
    thread.start()
    try:
        while thread.is_alive() and time.monotonic() < deadline:
            thread.join(0.2)
    except KeyboardInterrupt as e:
        sig = signal.Signals(getattr(e, "signum", signal.SIGINT))
        raise CoordinatorError(f"{sig.name} while {who} waited for the coordinator at {addr}: stopped before "
                               "training", exit_code=128 + int(sig), exit_now=True) from None
    if thread.is_alive():
        if kwargs.get("process_id") != 0 and "coordinator_address" in kwargs and not _reachable(addr):
            msg = (f"{who} could not reach the coordinator at {addr} within {timeout:g} s (--coordinator_timeout): "
                   "start process 0 with the same --coordinator_address, check that this host and port are "
                   "process 0's and open from here, or raise --coordinator_timeout")
        else:
            msg = (f"{who}: not every process joined the coordinator at {addr} within {timeout:g} s "
                   f"(--coordinator_timeout): start all {n or 'the'} processes with the same --coordinator_address "
                   "and --num_processes, or raise --coordinator_timeout")
        raise CoordinatorError(msg, exit_now=True)
    e = outcome.get("error")
    if e is not None:
        if kwargs.get("process_id") == 0 and "RPC server" in str(e):
            raise CoordinatorError(f"process 0 cannot start the coordinator at {addr}: its port is in use (taken "
                                   "since it was checked); give every process another port") from e
        raise e
