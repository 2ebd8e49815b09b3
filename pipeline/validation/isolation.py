"""Validating one asset in a child process with a time and a memory limit.

``ganhead validate`` runs on files from anywhere, and some hostile files hang or crash the
libraries that read them (a FIFO named as a texture, reference cycles that take minutes to
compose, a deeply nested USD dictionary that overflows the parser's stack, an image header that
asks for gigabytes). Each asset is therefore checked in a forked child: the parent waits at most
``seconds`` for its report, and the child may allocate at most ``memory_mb`` MiB of address space
beyond what it inherited. When the child runs out of time, memory or dies, the asset gets one
failed result, ``ganhead:Validator``, with one issue:

- ``ganhead:Validator.ValidatorTimeout``: no report within the time limit (the child is killed);
- ``ganhead:Validator.ResourceLimit``: the child hit the memory limit;
- ``ganhead:Validator.ValidatorCrashed``: the child died (a signal or an unexpected exit).

The other assets of the same call are checked as usual.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pipeline.validation.issue import Issue, Severity

VALIDATOR_RULE = "ganhead:Validator"
VALIDATOR_DOC = "The validator finished this asset within its time and memory limits without crashing."
DEFAULT_SECONDS = 120.0
DEFAULT_MEMORY_MB = 4096


@dataclass(frozen=True)
class ValidationLimits:
    """Limits for validating one asset in a child process.

    Attributes:
        seconds: wall time for one asset (all its rules and LOD variants).
        memory_mb: address space the child may add to what it inherits from the parent, MiB.
    """

    seconds: float = DEFAULT_SECONDS
    memory_mb: int = DEFAULT_MEMORY_MB


class _OutOfMemory(Exception):
    pass


def _vm_size() -> int:
    """This process's virtual size in bytes (0 when /proc is not there)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _limit_memory(extra_mb: int) -> None:
    import resource

    limit = _vm_size() + extra_mb * (1 << 20)
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def _child(conn: Any, work: Callable[[], Any], memory_mb: int) -> None:
    try:
        import faulthandler

        faulthandler.disable()  # a crash is reported by the parent; no dump of this process's stacks
        _limit_memory(memory_mb)
        try:
            result: tuple[str, Any] = ("ok", work())
        except MemoryError as err:
            result = ("memory", f"ran out of memory under the {memory_mb} MiB limit ({err or 'MemoryError'})")
        except RecursionError:
            result = ("crash", "recursion too deep (a hostile nesting depth)")
        except BaseException as err:  # noqa: BLE001 - the parent must get a report, whatever happened
            frames = traceback.extract_tb(err.__traceback__)
            where = f" at {os.path.basename(frames[-1].filename)}:{frames[-1].lineno}" if frames else ""
            result = ("crash", f"{type(err).__name__}: {str(err)[:300]}{where}")
        try:
            conn.send(result)
        except MemoryError:
            conn.send(("memory", f"ran out of memory under the {memory_mb} MiB limit while sending the report"))
    finally:
        conn.close()
        os._exit(0)  # no atexit handlers or buffers of the parent's


def _signal_name(code: int) -> str:
    with contextlib.suppress(ValueError):
        return signal.Signals(code).name
    return f"signal {code}"


def run_isolated(work: Callable[[], Any], limits: ValidationLimits) -> tuple[str, Any]:
    """Run ``work()`` in a forked child under ``limits``.

    Returns:
        ``("ok", value)`` with what ``work`` returned, or ``(error, message)`` with ``error`` one
        of ``ValidatorTimeout``, ``ResourceLimit``, ``ValidatorCrashed``.
    """
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(send, work, limits.memory_mb), daemon=True)
    child.start()
    send.close()
    deadline = time.monotonic() + limits.seconds
    outcome: tuple[str, Any] | None = None
    try:
        while outcome is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                outcome = ("ValidatorTimeout", f"no result within {limits.seconds:g} s; the validator was stopped")
                break
            if receive.poll(min(remaining, 0.25)):
                try:
                    kind, value = receive.recv()
                except (EOFError, OSError):
                    kind, value = "died", None
                if kind == "ok":
                    outcome = ("ok", value)
                elif kind == "memory":
                    outcome = ("ResourceLimit", value)
                elif kind == "crash":
                    outcome = ("ValidatorCrashed", f"the validator failed: {value}")
                else:
                    child.join(5)
                    outcome = _died(child.exitcode, limits)
            elif not child.is_alive() and not receive.poll(0):
                outcome = _died(child.exitcode, limits)
    finally:
        if child.is_alive():
            child.kill()
        child.join(10)
        receive.close()
    return outcome


def _died(code: int | None, limits: ValidationLimits) -> tuple[str, str]:
    if code is not None and code < 0:
        name = _signal_name(-code)
        if -code in (signal.SIGABRT, signal.SIGKILL):
            why = f"the validator process died ({name}); possibly the {limits.memory_mb} MiB memory limit"
        else:
            why = f"the validator process died ({name})"
        return ("ValidatorCrashed", why)
    return ("ValidatorCrashed", f"the validator process exited with status {code} without a report")


def limit_issue(error: str, display: str, message: str) -> Issue:
    """The one issue of an asset whose child process did not report."""
    return Issue(f"{VALIDATOR_RULE}.{error}", Severity.ERROR, (display, ""), message)
