"""The command-line plumbing every prjax command shares (docs/design.md).

* ``--config.<field>=value`` overrides (:func:`split_overrides`; parsed and applied by
  :func:`prjax.config.apply_overrides`);
* the arguments that name a trained network (:func:`add_checkpoint_arguments`:
  ``--checkpoint``, ``--which``, ``--config``) and :func:`load_network`;
* paths: every path argument is made absolute where it comes in (``type=path``), so
  a command works from any directory with relative paths;
* errors: :func:`run` prints a :class:`~prjax.errors.PRJaxError` as one line on stderr
  and returns exit status 2 (:class:`~prjax.errors.Interrupted`: 128 + the signal; a bare Ctrl-C or
  SIGTERM: the one line "interrupted" and 130 / 143); any other exception is a bug and keeps its traceback.
  ``--traceback`` shows the trace of a PRJaxError too.

The commands themselves live in :mod:`prjax.tools` (console scripts ``prjax-train``,
``prjax-evaluate``, ``prjax-predict``, ``prjax-export``, ``prjax-study``,
``prjax-robustness``).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import warnings
from typing import Callable, Sequence

import prjax
from prjax import checkpoint as ckpt_lib
from prjax.errors import EXIT_USER_ERROR, PRJaxError, PRJaxWarning, UsageError
from prjax.paths import absolute

OVERRIDE_PREFIX = "--config."


def path(text: str):
    """argparse ``type=`` of every path argument: absolute against the current directory."""
    return absolute(text)


def split_overrides(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Separate ``--config.a.b=v`` / ``--config.a.b v`` from the other arguments -> (rest, ["a.b=v", ...])."""
    rest, overrides = [], []
    argv = list(argv)
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith(OVERRIDE_PREFIX):
            body = a[len(OVERRIDE_PREFIX):]
            if "=" not in body:
                if i + 1 >= len(argv):
                    raise UsageError(f"{a} needs a value")
                body = f"{body}={argv[i + 1]}"
                i += 1
            overrides.append(body)
        else:
            rest.append(a)
        i += 1
    return rest, overrides


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with ``--traceback`` (every command has it)."""
    p = argparse.ArgumentParser(prog=prog, description=description,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--traceback", action="store_true", help="show the Python trace of an error")
    return p


def add_checkpoint_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--checkpoint", type=path, required=required,
                   help="training work directory, its checkpoints/ or best/ folder, or a step directory")
    p.add_argument("--which", default="best", choices=("best", "latest"),
                   help="for a work directory: the best-validation or the latest checkpoint")
    p.add_argument("--config", type=path,
                   help="config file, or a shipped config by name (nyu, configs/nyu.py); default: the config.json "
                        "saved by training. Any field can "
                        "be overridden with --config.<field>=value (without --config: the saved config's "
                        "data and evaluation fields; the checkpoint fixes the model)")


def load_network(args, overrides: Sequence[str]) -> ckpt_lib.Checkpoint:
    """The network named by :func:`add_checkpoint_arguments`' arguments, with the config overrides."""
    return ckpt_lib.load_for_inference(args.checkpoint, args.config, overrides, args.which)


@contextlib.contextmanager
def one_line_warnings():
    """Within: a :class:`~prjax.errors.PRJaxWarning` prints as ``warning: <message>`` (one line, no source)."""
    previous = warnings.formatwarning

    def fmt(message, category, filename, lineno, line=None):
        if issubclass(category, PRJaxWarning):
            return f"warning: {message}\n"
        return previous(message, category, filename, lineno, line)

    warnings.formatwarning = fmt
    try:
        yield
    finally:
        warnings.formatwarning = previous


class Terminated(KeyboardInterrupt):
    """SIGTERM (what schedulers and ``kill`` send) while a command runs: stops it like Ctrl-C."""
    signum = signal.SIGTERM


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within (main thread only): SIGTERM raises :class:`Terminated`, so it stops a command the way Ctrl-C's
    ``KeyboardInterrupt`` does (``finally`` blocks run; training's own handler takes over in its loop)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, frame):
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run(body: Callable[[argparse.Namespace, list[str]], int | None], p: argparse.ArgumentParser,
        argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` with ``p`` (overrides split off), run ``body(args, overrides)``; user errors -> exit 2."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    traceback = "--traceback" in argv
    try:
        with sigterm_as_interrupt():
            rest, overrides = split_overrides(argv)
            args = p.parse_args(rest)
            prjax.enable_compilation_cache()
            with one_line_warnings():
                return int(body(args, overrides) or 0)
    except PRJaxError as e:
        if traceback:
            raise
        print(f"error: {e}", file=sys.stderr)
        code = getattr(e, "exit_code", EXIT_USER_ERROR)
        if getattr(e, "exit_now", False):     # a thread stuck in C++ (prjax.errors.CoordinatorError): no shutdown
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    except KeyboardInterrupt as e:       # Ctrl-C or SIGTERM outside a loop that handles them: one line
        if traceback:
            raise
        print("interrupted", file=sys.stderr)
        return 128 + int(getattr(e, "signum", signal.SIGINT))
