"""Multi-process (multi-host) training: which ``jax.distributed.initialize`` arguments a run asks for (the
config, ``PRJAX_*`` / ``JAX_*`` environment variables, JAX's cluster auto-detection) and the call itself,
before anything touches a device."""
from __future__ import annotations

import logging
import os

import jax

from prjax.errors import ConfigError

__all__ = ["ENV_COORDINATOR", "ENV_ENABLE", "ENV_NUM_PROCESSES", "ENV_PROCESS_ID", "distributed_arguments",
           "maybe_initialize_distributed"]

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
    is already up. Returns whether this process is part of a multi-process run.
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
    log.info("jax.distributed.initialize(%s)", kwargs)
    jax.distributed.initialize(**kwargs)
    return True
