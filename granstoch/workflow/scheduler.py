"""Resumable parameter sweeps: tasks, a dependency-aware scheduler and executors.

A sweep is a list of :class:`Task` objects.  Each task has a deterministic key computed
from everything that defines it (kind, scene, nominal distance from jamming
``delta = phi - phi_J``, compression step ``dphi``, sample number, extra parameters and the
keys it depends on), so the same command always produces the same keys.  Finished tasks
are written by the calling process -- the only writer -- into a :class:`granstoch.store.Store`
(one small HDF5 file per task, renamed into place atomically).  Rerunning a sweep skips
every task whose result exists and recomputes only the others: a sweep killed at any
moment, SIGKILL included, resumes with nothing lost but the tasks in flight.

Executors
---------
``"process"`` (default)
    A local :class:`concurrent.futures.ProcessPoolExecutor`; no server needed.
``"serial"``
    Runs tasks in the calling process (debugging, tiny sweeps, tests).
``"dask"``
    A ``dask.distributed`` cluster (optional extra ``pip install "dask[distributed]"``):
    pass ``executor="dask"`` for a :class:`distributed.LocalCluster`, ``"dask://host:port"``
    (or ``"tcp://..."``) for a running scheduler, or a ``distributed.Client``.
Any :class:`concurrent.futures.Executor` instance works as well.

Task functions are module-level callables ``fn(task, inputs) -> dict`` (picklable), where
``inputs`` maps each required key to its stored result tree.  They must be deterministic
functions of their arguments (seeded from ``task``), which makes a resumed sweep identical
to an uninterrupted one.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import os
import socket
import sys
import time
import traceback
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import numpy as np

from ..errors import SweepError
from ..engine.scene import Scene
from .store import Store
from .tasks import Task, canonical

__all__ = ["SweepReport", "run_sweep", "demo_task", "demo_tasks"]


# --------------------------------------------------------------------------- execution
def _call(fn, task, inputs):
    """Worker side: run one task, time it, never let an exception escape unpickled."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        result = fn(task, inputs)
        if not isinstance(result, dict):
            raise TypeError(f"task function returned {type(result).__name__}, not dict")
        err = None
    except BaseException as exc:  # noqa: BLE001 -- reported to the owner
        result, err = None, "".join(traceback.format_exception(type(exc), exc,
                                                                exc.__traceback__))
    info = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "host": socket.gethostname(), "pid": os.getpid()}
    return result, err, info


class _Adapter:
    """Uniform submit / wait over concurrent.futures and dask.distributed."""

    def __init__(self, executor, workers):
        self.own = None
        self.cluster = None
        self.dask = False
        self.workers = workers or max(1, (os.cpu_count() or 1))
        if executor is None or executor == "process":
            self.ex = self.own = cf.ProcessPoolExecutor(max_workers=self.workers)
        elif executor == "serial":
            self.ex = None
            self.workers = 1
        elif isinstance(executor, str) and (executor == "dask" or "://" in executor):
            try:
                import distributed
            except ImportError as exc:  # pragma: no cover - optional extra
                raise ImportError('executor="dask" needs: pip install "dask[distributed]"') \
                    from exc
            if executor == "dask":
                self.cluster = distributed.LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=True,
                    dashboard_address=None)
                self.ex = self.own = distributed.Client(self.cluster)
            else:
                self.ex = self.own = distributed.Client(executor.replace("dask://", "tcp://"))
            self.dask = True
        elif hasattr(executor, "submit"):
            self.ex = executor
            self.dask = type(executor).__module__.startswith("distributed")
            if self.dask:
                self.workers = max(1, len(executor.scheduler_info().get("workers", {})))
        else:
            raise ValueError(
                f"executor must be 'process', 'serial', 'dask', a dask address or an "
                f"Executor, got {executor!r}")

    def submit(self, fn, task, inputs):
        if self.ex is None:
            f = cf.Future()
            f.set_result(_call(fn, task, inputs))
            return f
        if self.dask:
            return self.ex.submit(_call, fn, task, inputs, pure=False)
        return self.ex.submit(_call, fn, task, inputs)

    def wait(self, futures):
        if self.dask:
            import distributed

            done, _ = distributed.wait(list(futures), return_when="FIRST_COMPLETED")
            return done
        done, _ = cf.wait(list(futures), return_when=cf.FIRST_COMPLETED)
        return done

    def close(self):
        if self.own is not None:
            if self.dask:
                self.own.close()
            else:
                self.own.shutdown(wait=True, cancel_futures=True)
        if self.cluster is not None:
            self.cluster.close()


@dataclasses.dataclass
class SweepReport:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    done : list of str
        Keys computed in this call.
    skipped : list of str
        Keys already complete in the store (resumed).
    failed : dict
        key -> traceback text of tasks that raised.
    blocked : list of str
        Keys not run because a task they require failed.
    wall_s : float
        Wall time of the call.
    task_wall_s : dict
        key -> wall time of each task computed in this call.
    """

    done: List[str]
    skipped: List[str]
    failed: Dict[str, str]
    blocked: List[str]
    wall_s: float
    task_wall_s: Dict[str, float]

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked


def _summary_line(key, result, info):
    s = result.get("summary", "") if isinstance(result, dict) else ""
    return f"{key}  {info['wall_s']:7.2f} s  {s}"


def run_sweep(tasks: Iterable[Task], fn: Callable, store, *, executor="process",
              workers: Optional[int] = None, progress: bool = True, quiet: bool = False,
              raise_on_failure: bool = False, desc: str = "tasks",
              max_in_flight: Optional[int] = None, log: Optional[Callable] = None
              ) -> SweepReport:
    """Run every task not yet in ``store``, writing each result as it finishes.

    Parameters
    ----------
    tasks : iterable of Task
        The sweep; tasks may require other tasks (by key), which must be in the list or
        already in the store.  Dependencies run first; independent tasks run in parallel.
    fn : callable
        ``fn(task, inputs) -> dict`` (module level, picklable; see module docstring).
    store : Store or path
        Result store; a path is opened as the owner (``mode="w"``).
    executor : str or Executor or distributed.Client
        See the module docstring.
    workers : int, optional
        Worker processes (default: number of CPUs).
    progress : bool
        Show a tqdm progress bar with an ETA.
    quiet : bool
        No progress bar and no per-task lines (for scripts).
    raise_on_failure : bool
        Raise :class:`SweepError` at the end if any task failed.
    max_in_flight : int, optional
        Cap on submitted-but-unfinished tasks (default ``2 * workers``).
    log : callable, optional
        Receives each per-task summary line (default: written above the progress bar).

    Returns
    -------
    SweepReport
    """
    t_start = time.perf_counter()
    tasks = list(tasks)
    by_key: Dict[str, Task] = {}
    for t in tasks:
        if not isinstance(t, Task):
            raise TypeError(f"tasks must be granstoch.sweep.Task, got {type(t).__name__}")
        by_key.setdefault(t.key, t)
    own_store = not isinstance(store, Store)
    if own_store:
        store = Store(store, mode="w")
    store._check_owner()
    try:
        complete = set(store.keys())
        for k, t in by_key.items():
            for r in t.requires:
                if r not in by_key and r not in complete:
                    raise ValueError(f"task {k!r} requires {r!r}, which is neither in the "
                                     f"sweep nor in the store")
        skipped = [k for k in by_key if k in complete]
        todo = [k for k in by_key if k not in complete]  # keeps the caller's order
        report = SweepReport(done=[], skipped=skipped, failed={}, blocked=[], wall_s=0.0,
                             task_wall_s={})
        if not todo:
            report.wall_s = time.perf_counter() - t_start
            return report
        bar = None
        if progress and not quiet:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(by_key), initial=len(skipped), desc=desc, unit="task",
                       dynamic_ncols=True, file=sys.stderr)
        if log is None:
            if quiet:
                log = lambda line: None  # noqa: E731
            elif bar is not None:
                log = bar.write
            else:
                log = print
        adapter = _Adapter(executor, workers)
        limit = max_in_flight or 2 * adapter.workers
        in_flight: Dict[Any, str] = {}
        waiting = list(todo)
        dead = set()
        try:
            while waiting or in_flight:
                # submit every ready task (dependencies complete), in order
                still = []
                for k in waiting:
                    t = by_key[k]
                    if any(r in dead for r in t.requires):
                        dead.add(k)
                        report.blocked.append(k)
                        continue
                    if len(in_flight) < limit and all(r in complete for r in t.requires):
                        inputs = {r: store.read(r) for r in t.requires}
                        in_flight[adapter.submit(fn, t, inputs)] = k
                    else:
                        still.append(k)
                waiting = still
                if not in_flight:
                    if waiting:  # unreachable unless a dependency cycle
                        raise ValueError(f"dependency cycle among {waiting[:3]} ...")
                    break
                for fut in adapter.wait(in_flight):
                    k = in_flight.pop(fut)
                    try:
                        result, err, info = fut.result()
                    except BaseException as exc:  # noqa: BLE001 (worker died)
                        result, err, info = None, repr(exc), {"wall_s": float("nan")}
                    if err is not None:
                        report.failed[k] = err
                        dead.add(k)
                        log(f"{k}  FAILED: {err.strip().splitlines()[-1]}")
                    else:
                        meta = {"task": json.dumps(canonical(by_key[k].describe())),
                                "key": k, **info,
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
                        store.write(k, result, meta)
                        complete.add(k)
                        report.done.append(k)
                        report.task_wall_s[k] = info["wall_s"]
                        log(_summary_line(k, result, info))
                    if bar is not None:
                        bar.update(1)
        finally:
            adapter.close()
            if bar is not None:
                bar.close()
        report.wall_s = time.perf_counter() - t_start
        if raise_on_failure and not report.ok:
            first = next(iter(report.failed.values()), "")
            raise SweepError(f"{len(report.failed)} task(s) failed, {len(report.blocked)} "
                             f"blocked; first failure:\n{first}")
        return report
    finally:
        if own_store:
            store.close()


# ------------------------------------------------------------------ a cheap demo task
def demo_task(task: Task, inputs: dict) -> dict:
    """A cheap deterministic task (for checking executors and resumption).

    Draws ``param["size"]`` normal numbers from the task's seed, sleeps
    ``param["sleep"]`` seconds, and adds the ``values`` of every required task.
    """
    p = task.param
    rng = np.random.default_rng(task.seed)
    values = rng.standard_normal(int(p.get("size", 16))) * (1.0 + task.delta)
    for key in task.requires:
        values = values + inputs[key]["values"]
    if p.get("fail", False):
        raise RuntimeError(f"demo task {task.key} asked to fail")
    time.sleep(float(p.get("sleep", 0.0)))
    return {"values": values, "total": float(values.sum()),
            "info": {"n": int(values.size), "label": f"sample {task.sample}"},
            "summary": f"total={values.sum():+.4f}"}


def demo_tasks(n_chains: int = 4, chain_length: int = 3, *, size: int = 16,
               sleep: float = 0.0, scene: Optional[Scene] = None) -> List[Task]:
    """Chains of :func:`demo_task` tasks, each link requiring the previous one."""
    scene = scene or Scene(name="demo", n=2)
    out = []
    for c in range(n_chains):
        prev: Tuple[str, ...] = ()
        for i in range(chain_length):
            t = Task("demo", scene, delta=0.1 * i, sample=c,
                     params={"size": size, "sleep": sleep}, requires=prev)
            out.append(t)
            prev = (t.key,)
    return out

