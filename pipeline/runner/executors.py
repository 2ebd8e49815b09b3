"""Where avatars are built: in this process, a local process pool, or a Ray cluster.

Every executor runs `pipeline.runner.avatar.run_avatar` per job and yields the results as they
finish. Memory stays bounded: at most ``workers`` avatars are in flight at any time, and only
small result dicts travel back (files go straight to the shared ``OUT/.cache``).

- `LocalExecutor`: ``workers == 1`` runs in this process; more start a ``spawn`` process pool
  whose workers run single-threaded (BLAS, OpenMP), so K workers use about K cores, and die
  with the run (Linux ``PR_SET_PDEATHSIG``), so a killed run leaves no writers behind. An avatar
  whose worker died (or that was in flight when another worker died) is tried once more in a new
  pool (`POOL_ATTEMPTS`), the lost try recorded in ``attempts``. Scripts
  that call `run_batch` with more than one worker need the usual ``if __name__ == "__main__":``
  guard (``spawn`` re-imports the main script).
- `RayExecutor` (extra ``ray``): one Ray task per avatar. Without an address it starts a Ray
  instance on this machine; with one (``ray://host:10001``, ``auto``) ``OUT`` must be a folder
  every node sees at the same path. An avatar whose worker process or node died is submitted
  again (at most `RAY_ATTEMPTS` tries; a dead node gets no new tasks, so the retry runs on
  another one). The cache makes a retry idempotent: stages that finished before the loss are
  reused. Each lost try is recorded in the result's ``attempts``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol

from pipeline.errors import UserError
from pipeline.runner.avatar import AvatarJob, describe_error, run_avatar

SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}
RAY_EXTRA = "ray"
RAY_ATTEMPTS = 3  # tries per avatar when its worker or node dies
POOL_ATTEMPTS = 2  # tries per avatar when its local pool worker dies (an OOM kill would likely repeat)
# Ray errors that mean the task's process or node went away (not that the avatar's code failed)
_LOST = ("NodeDiedError", "WorkerCrashedError", "ObjectLostError", "OwnerDiedError", "LocalRayletDiedError",
         "ObjectReconstructionFailedError")  # fmt: skip


class Executor(Protocol):
    """Runs avatar jobs and yields their result dicts in completion order."""

    workers: int

    def run(self, jobs: Sequence[AvatarJob]) -> Iterator[dict[str, Any]]:
        """Run ``jobs``; yields one result per job (a crash becomes a ``failed`` result)."""
        ...


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def crashed(job: AvatarJob, why: str) -> dict[str, Any]:
    """The result of a job whose worker died or could not be reached."""
    return {
        **job.spec.facts(),
        "status": "failed",
        "error": why,
        "issues": [],
        "stages": {},
        "artifacts": {},
        "published": {},
    }


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables (inherited by processes started inside), then restore them."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def keep_freed_memory() -> None:
    """Let glibc keep freed memory for reuse instead of handing it back to the kernel at once.

    The stages allocate and free many large arrays (lattices, network blocks, texture maps); with
    glibc's defaults most become fresh mappings whose pages fault in again, seconds of system time
    per avatar. Below 32 MiB (glibc's largest mmap threshold) blocks now come from the heap, which
    keeps up to 512 MiB of free memory; the peak resident size grows by about 0.2 GB.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return
    m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
    mallopt(m_mmap_threshold, 32 << 20)
    mallopt(m_trim_threshold, 512 << 20)
    mallopt(m_top_pad, 64 << 20)


def _init_worker() -> None:
    """Pool worker start: die with the parent, and leave Ctrl-C to it; keep freed memory."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_memory()
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


class LocalExecutor:
    """This machine: in-process for one worker, a process pool for more.

    Args:
        workers: parallel avatars (>= 1); None: one per core.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()

    def run(self, jobs: Sequence[AvatarJob]) -> Iterator[dict[str, Any]]:
        if self.workers == 1 or len(jobs) <= 1:
            keep_freed_memory()
            for job in jobs:
                yield run_avatar(job)
            return
        yield from self._pool(list(jobs))

    def _pool(self, jobs: list[AvatarJob]) -> Iterator[dict[str, Any]]:
        import multiprocessing

        todo = list(reversed(jobs))
        lost_tries: dict[str, list[str]] = {}
        died = "worker process died (killed or out of memory)"

        def lost_or_retry(job: AvatarJob) -> dict[str, Any] | None:
            """A job whose worker died: queue it again (bounded), or its failed result."""
            tries = lost_tries.setdefault(job.spec.id, [])
            if len(tries) + 1 < POOL_ATTEMPTS:
                tries.append(f"try {len(tries) + 1} lost: {died}")
                todo.append(job)
                return None
            return {**crashed(job, died), "attempts": list(tries)}

        while todo:
            broken = False
            pool = ProcessPoolExecutor(
                max_workers=min(self.workers, len(todo)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
            )
            in_flight: dict[Future, AvatarJob] = {}
            finished = False
            try:
                while (todo or in_flight) and not broken:
                    while todo and len(in_flight) < self.workers:
                        job = todo.pop()
                        with _environment(SINGLE_THREAD_ENV):  # workers are spawned inside submit()
                            in_flight[pool.submit(run_avatar, job)] = job
                    done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in done:
                        job = in_flight.pop(future)
                        try:
                            result = future.result()
                            result["attempts"] = list(lost_tries.get(job.spec.id, []))
                            yield result
                        except BrokenProcessPool:
                            broken = True
                            failed = lost_or_retry(job)
                            if failed is not None:
                                yield failed
                        except Exception as err:  # noqa: BLE001 - e.g. an unpicklable result
                            yield crashed(job, f"worker error: {describe_error(err)}")
                if broken:  # the other in-flight jobs died with the pool; they and the rest get a new pool
                    for job in in_flight.values():
                        failed = lost_or_retry(job)
                        if failed is not None:
                            yield failed
                    in_flight.clear()
                finished = True
            finally:
                # interrupted (Ctrl-C, an error): do not block here; avatars in flight finish in their
                # workers or die with this process, and a rerun deletes half-done workspaces
                pool.shutdown(wait=finished and not broken, cancel_futures=True)


def require_ray() -> Any:
    """The ``ray`` module, or a one-line error naming the extra to install.

    Raises:
        UserError: Ray is not installed.
    """
    try:
        import ray
    except ImportError as err:
        raise UserError(
            f"--executor ray: Ray is not installed; install the '{RAY_EXTRA}' extra "
            f"(pip install 'ganhead-pipeline[{RAY_EXTRA}]')"
        ) from err
    return ray


def _ray_task(job: AvatarJob) -> dict[str, Any]:
    keep_freed_memory()
    return run_avatar(job)


class RayExecutor:
    """A Ray cluster (extra ``ray``): one task per avatar, at most ``workers`` in flight.

    Args:
        workers: tasks in flight; None: one per core of this machine.
        address: a running cluster (``auto``, ``ray://host:10001``); None starts Ray on this machine
            with ``workers`` CPUs and stops it afterwards.
    """

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.workers = workers or default_workers()
        self.address = address
        self.ray = require_ray()

    def _start(self) -> bool:
        ray = self.ray
        if ray.is_initialized():
            return False
        import pipeline

        env = dict(SINGLE_THREAD_ENV)
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if self.address is None:  # a Ray on this machine: its workers import this very checkout
            root = str(Path(pipeline.__file__).resolve().parents[1])
            env["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
            kwargs["num_cpus"] = self.workers
        else:  # a cluster: its nodes have ganhead-pipeline installed
            kwargs["address"] = self.address
        kwargs["runtime_env"] = {"env_vars": env}
        try:
            ray.init(**kwargs)
        except Exception as err:  # noqa: BLE001 - ray raises many kinds; the user needs one line
            raise UserError(f"--executor ray: cannot start or reach Ray ({type(err).__name__}: {err})") from err
        return True

    def run(self, jobs: Sequence[AvatarJob]) -> Iterator[dict[str, Any]]:
        ray = self.ray
        started = self._start()
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        todo: list[tuple[AvatarJob, list[str]]] = [(job, []) for job in reversed(jobs)]
        in_flight: dict[Any, tuple[AvatarJob, list[str]]] = {}
        try:
            while todo or in_flight:
                while todo and len(in_flight) < self.workers:
                    job, attempts = todo.pop()
                    in_flight[task.remote(job)] = (job, attempts)
                done, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in done:
                    job, attempts = in_flight.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as err:  # noqa: BLE001 - a lost worker or node fails one avatar
                        line = describe_error(err)
                        if lost(err) and len(attempts) + 1 < RAY_ATTEMPTS:
                            attempts = [*attempts, f"try {len(attempts) + 1} lost: {line}"]
                            todo.append((job, attempts))  # to the front: the dead node gets nothing new
                            continue
                        result = crashed(job, f"ray task failed: {line}")
                    result["attempts"] = attempts
                    yield result
        finally:
            for ref in in_flight:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def lost(err: BaseException) -> bool:
    """The Ray error says the task's worker process or node went away."""
    names = {cls.__name__ for cls in type(err).__mro__}
    cause = getattr(err, "cause", None)
    if cause is not None:
        names |= {cls.__name__ for cls in type(cause).__mro__}
    return any(name in names for name in _LOST)


def make_executor(kind: str, workers: int | None, address: str | None = None) -> LocalExecutor | RayExecutor:
    """The executor for ``executor.kind``.

    Raises:
        UserError: an unknown kind, or ``ray`` without Ray installed.
    """
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise UserError(f"--executor: expected local or ray, got {kind!r}")
