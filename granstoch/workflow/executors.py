"""Executors of a sweep behind one small interface: submit, wait, close.

``"process"`` (default)
    A local :class:`concurrent.futures.ProcessPoolExecutor` whose workers die with the
    owner (:func:`granstoch.workflow.workers.worker_init`); no server needed.
``"serial"``
    Runs tasks in the calling process (debugging, tiny sweeps, tests).
``"dask"``
    A ``dask.distributed`` cluster (optional extra ``pip install "dask[distributed]"``):
    ``"dask"`` for a :class:`distributed.LocalCluster` (its worker processes get
    ``OMP_NUM_THREADS`` = cores // workers unless set, as the process pool's),
    ``"dask://host:port"`` (or ``"tcp://..."``) for a running scheduler, or a
    ``distributed.Client``.
Any :class:`concurrent.futures.Executor` instance works as well.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
from typing import Any, Callable, Iterable, Optional, Sequence, Set, Tuple

from .workers import call_task, worker_init

__all__ = ["Runner", "SerialRunner", "PoolRunner", "ExecutorRunner", "make_runner"]


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Runner:
    """Uniform submit / wait / close over the executors (base class: serial semantics).

    Attributes
    ----------
    workers : int
        How many tasks may run at once.
    """

    workers: int = 1

    def submit(self, fn: Callable, task: Any, inputs: dict) -> cf.Future:
        """Start ``call_task(fn, task, inputs)``; returns its future."""
        f: cf.Future = cf.Future()
        f.set_result(call_task(fn, task, inputs))
        return f

    def wait(self, futures: Iterable[Any]) -> Set[Any]:
        """Block until at least one future is done; return the done ones."""
        done, _ = cf.wait(list(futures), return_when=cf.FIRST_COMPLETED)
        return done

    def close(self, cancel: bool = False) -> None:
        """Release the executor; ``cancel`` stops running tasks (Ctrl-C, errors)."""


class SerialRunner(Runner):
    """Tasks run in the calling process, one at a time."""


class PoolRunner(Runner):
    """A local process pool whose workers die with their owner.

    Parameters
    ----------
    workers : int
        Worker processes.
    handles : sequence of (int, int, int)
        Descriptors the workers must close (the store's lock).

    Attributes
    ----------
    threads : int
        OpenMP threads per worker: the usable cores divided among the workers (at
        least 1), set as ``OMP_NUM_THREADS`` in each worker unless already set.
    """

    def __init__(self, workers: int, handles: Sequence[Tuple[int, int, int]] = ()):
        self.workers = workers
        self.threads = max(1, _usable_cpus() // max(1, workers))
        ctx = multiprocessing.get_context()
        parent = None if ctx.get_start_method() == "forkserver" else os.getpid()
        self._before = set(multiprocessing.active_children())
        self._ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                          initializer=worker_init,
                                          initargs=(parent, tuple(handles), 0.5,
                                                    self.threads))

    def submit(self, fn: Callable, task: Any, inputs: dict) -> cf.Future:
        return self._ex.submit(call_task, fn, task, inputs)

    def close(self, cancel: bool = False) -> None:
        if not cancel:
            self._ex.shutdown(wait=True)
            return
        self._ex.shutdown(wait=False, cancel_futures=True)
        mine = [p for p in multiprocessing.active_children() if p not in self._before]
        for p in mine:
            p.terminate()
        for p in mine:
            p.join(timeout=5)
        self._ex.shutdown(wait=True)


class ExecutorRunner(Runner):
    """Any ``concurrent.futures.Executor`` or ``distributed.Client``.

    Parameters
    ----------
    executor : Executor or distributed.Client
        Where tasks run.
    workers : int
        Parallelism to plan for (ignored for a dask client: its worker count is used).
    own : bool
        Close the executor (and ``cluster``) in :meth:`close`.
    cluster : object, optional
        A dask cluster to close with the client.
    """

    def __init__(self, executor: Any, workers: int, own: bool = False,
                 cluster: Any = None):
        self._ex, self._own, self._cluster = executor, own, cluster
        self._dask = type(executor).__module__.startswith("distributed")
        self.workers = workers
        if self._dask:
            self.workers = max(1, len(executor.scheduler_info().get("workers", {})))

    def submit(self, fn: Callable, task: Any, inputs: dict) -> Any:
        if self._dask:
            return self._ex.submit(call_task, fn, task, inputs, pure=False)
        return self._ex.submit(call_task, fn, task, inputs)

    def wait(self, futures: Iterable[Any]) -> Set[Any]:
        if not self._dask:
            return super().wait(futures)
        import distributed  # optional dependency, not a granstoch module

        done, _ = distributed.wait(list(futures), return_when="FIRST_COMPLETED")
        return done

    def close(self, cancel: bool = False) -> None:
        if self._own:
            if self._dask:
                self._ex.close()
            else:
                self._ex.shutdown(wait=not cancel, cancel_futures=True)
        if self._cluster is not None:
            self._cluster.close()


def _dask_runner(executor: str, workers: int) -> ExecutorRunner:
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - optional extra
        raise ImportError('executor="dask" needs: pip install "dask[distributed]"') from exc
    if executor == "dask":
        # each worker process its share of the cores for OpenMP, as in PoolRunner
        env = ({} if os.environ.get("OMP_NUM_THREADS")
               else {"OMP_NUM_THREADS": str(max(1, _usable_cpus() // max(1, workers)))})
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           env=env)
        return ExecutorRunner(distributed.Client(cluster), workers, own=True,
                              cluster=cluster)
    client = distributed.Client(executor.replace("dask://", "tcp://"))
    return ExecutorRunner(client, workers, own=True)


def make_runner(executor: Any = "process", workers: Optional[int] = None,
                handles: Sequence[Tuple[int, int, int]] = ()) -> Runner:
    """The runner for an ``executor`` argument of :func:`run_sweep`.

    Parameters
    ----------
    executor : str, Executor or distributed.Client
        ``"process"`` (or None), ``"serial"``, ``"dask"``, ``"dask://host:port"`` /
        ``"tcp://host:port"``, or an object with ``submit``.
    workers : int, optional
        Parallel workers (default: the CPU count).
    handles : sequence of (int, int, int)
        Descriptors local workers must close.

    Returns
    -------
    Runner

    Raises
    ------
    ValueError
        An unknown ``executor``.
    """
    n = workers or max(1, os.cpu_count() or 1)
    if executor is None or executor == "process":
        return PoolRunner(n, handles)
    if executor == "serial":
        return SerialRunner()
    if isinstance(executor, str) and (executor == "dask" or "://" in executor):
        return _dask_runner(executor, n)
    if hasattr(executor, "submit"):
        return ExecutorRunner(executor, n)
    raise ValueError(f"executor must be 'process', 'serial', 'dask', a dask address or an "
                     f"Executor, got {executor!r}")
