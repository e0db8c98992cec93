"""Resumable parameter sweeps: a dependency-aware scheduler over the executors.

A sweep is a list of :class:`Task` objects.  Each task has a deterministic key computed
from everything that defines it (kind, scene, nominal distance from jamming
``delta = phi - phi_J``, compression step ``dphi``, sample number, extra parameters and the
keys it depends on), so the same command always produces the same keys.  Finished tasks
are written by the calling process -- the only writer -- into a
:class:`granstoch.workflow.store.Store` (one small HDF5 file per task, sealed with a
checksum and renamed into place atomically).

Rerunning a sweep first verifies every stored task of the sweep (checksum, schema and
version): damaged ones are reported by name, moved aside and recomputed with the missing
ones; intact ones are skipped.  A sweep killed at any moment, SIGKILL included, resumes
with nothing lost but the tasks in flight: its workers die with it
(:mod:`granstoch.workflow.workers`) and its lock dies with it
(:mod:`granstoch.workflow.lock`).  Ctrl-C stops the workers and raises
:class:`KeyboardInterrupt` after the finished results are stored.

Executors: see :mod:`granstoch.workflow.executors`.

Task functions are module-level callables ``fn(task, inputs) -> dict`` (picklable), where
``inputs`` maps each required key to its stored result tree.  They must be deterministic
functions of their arguments (seeded from ``task``), which makes a resumed sweep identical
to an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import threading
import time
import types
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Tuple

from ..errors import SweepError
from .demo import demo_task, demo_tasks
from .executors import Runner, make_runner
from .progress import Progress
from .store import Store
from .tasks import Task, canonical

__all__ = ["SweepReport", "run_sweep", "demo_task", "demo_tasks"]


def _frozen_map(d: Mapping) -> Mapping:
    return types.MappingProxyType(dict(d))


@dataclasses.dataclass(frozen=True)
class SweepReport:
    """What :func:`run_sweep` did (frozen).

    Attributes
    ----------
    done : tuple of str
        Keys computed in this call.
    skipped : tuple of str
        Keys already complete and intact in the store (resumed).
    failed : mapping of str to str
        key -> traceback text of tasks that raised.
    blocked : tuple of str
        Keys not run because a task they require failed.
    wall_s : float
        Wall time of the call [s].
    task_wall_s : mapping of str to float
        key -> wall time [s] of each task computed in this call.
    damaged : mapping of str to str
        key -> why its stored file was rejected (it was moved aside to
        ``<key>.h5.damaged`` and recomputed).
    """

    done: Tuple[str, ...]
    skipped: Tuple[str, ...]
    failed: Mapping[str, str]
    blocked: Tuple[str, ...]
    wall_s: float
    task_wall_s: Mapping[str, float]
    damaged: Mapping[str, str] = dataclasses.field(default_factory=lambda: _frozen_map({}))

    def __post_init__(self):
        for name in ("done", "skipped", "blocked"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        for name in ("failed", "task_wall_s", "damaged"):
            object.__setattr__(self, name, _frozen_map(getattr(self, name)))

    @property
    def ok(self) -> bool:
        """True when no task failed or was blocked."""
        return not self.failed and not self.blocked

    def __reduce__(self):  # mapping proxies do not pickle: rebuild from plain dicts
        return (SweepReport, (self.done, self.skipped, dict(self.failed), self.blocked,
                              self.wall_s, dict(self.task_wall_s), dict(self.damaged)))


@dataclasses.dataclass
class _Tally:
    """Mutable accumulator of one run (private; frozen into a SweepReport at the end)."""

    skipped: List[str]
    damaged: Dict[str, str]
    done: List[str] = dataclasses.field(default_factory=list)
    failed: Dict[str, str] = dataclasses.field(default_factory=dict)
    blocked: List[str] = dataclasses.field(default_factory=list)
    task_wall_s: Dict[str, float] = dataclasses.field(default_factory=dict)

    def freeze(self, t_start: float) -> SweepReport:
        return SweepReport(self.done, self.skipped, self.failed, self.blocked,
                           time.perf_counter() - t_start, self.task_wall_s, self.damaged)


@dataclasses.dataclass
class _Plan:
    """The sweep's tasks and what is known about them during the run."""

    by_key: Dict[str, Task]
    complete: set
    waiting: List[str]
    dead: set = dataclasses.field(default_factory=set)
    in_flight: Dict[Any, str] = dataclasses.field(default_factory=dict)


# ------------------------------------------------------------------------- set-up
def _index(tasks: Iterable[Task]) -> Dict[str, Task]:
    by_key: Dict[str, Task] = {}
    for t in tasks:
        if not isinstance(t, Task):
            raise TypeError(f"tasks must be granstoch.workflow.Task, got {type(t).__name__}")
        by_key.setdefault(t.key, t)
    return by_key


def _verify_stored(store: Store, by_key: Dict[str, Task], log: Callable[[str], None]
                   ) -> Dict[str, str]:
    """Check every stored task of the sweep; move damaged ones aside (recomputed later)."""
    present = [k for k in by_key if k in store]
    inventory = store.inventory(present)
    for key, why in inventory.damaged.items():
        moved = store.quarantine(key)
        log(f"{key}  DAMAGED, recomputing (moved to {moved}): {why}")
    return dict(inventory.damaged)


def _check_requirements(by_key: Dict[str, Task], complete: set) -> None:
    for k, t in by_key.items():
        for r in t.requires:
            if r not in by_key and r not in complete:
                raise ValueError(f"task {k!r} requires {r!r}, which is neither in the "
                                 f"sweep nor in the store")


def _default_log(log: Optional[Callable], quiet: bool, progress: Progress
                 ) -> Callable[[str], None]:
    if log is not None:
        return log
    if quiet:
        return lambda line: None
    if progress.enabled:
        return progress.write
    return print


def _kind_totals(by_key: Dict[str, Task]) -> Dict[str, int]:
    out: Dict[str, int] = {}
    for t in by_key.values():
        out[t.kind] = out.get(t.kind, 0) + 1
    return out


# ------------------------------------------------------------------------ the loop
def _submit_ready(plan: _Plan, runner: Runner, fn: Callable, store: Store, limit: int,
                  tally: _Tally) -> None:
    """Submit every task whose requirements are complete (in the caller's order)."""
    still = []
    for k in plan.waiting:
        t = plan.by_key[k]
        if any(r in plan.dead for r in t.requires):
            plan.dead.add(k)
            tally.blocked.append(k)
            continue
        if len(plan.in_flight) < limit and all(r in plan.complete for r in t.requires):
            inputs = {r: store.read(r) for r in t.requires}
            plan.in_flight[runner.submit(fn, t, inputs)] = k
        else:
            still.append(k)
    plan.waiting = still


def _store_result(plan: _Plan, store: Store, key: str, result: dict, info: dict,
                  tally: _Tally, log: Callable[[str], None]) -> None:
    meta = {"task": json.dumps(canonical(plan.by_key[key].describe())), "key": key,
            **info, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
    store.write(key, result, meta)
    plan.complete.add(key)
    tally.done.append(key)
    tally.task_wall_s[key] = info["wall_s"]
    summary = result.get("summary", "")
    log(f"{key}  {info['wall_s']:7.2f} s  {summary}")


def _wait(runner: Runner, plan: _Plan, guard: Optional["_InterruptGuard"]) -> set:
    """The finished futures (blocking); Ctrl-C interrupts the wait itself at once."""
    if guard is None:
        return runner.wait(plan.in_flight)
    guard.check()
    guard.waiting = True
    try:
        return runner.wait(plan.in_flight)
    finally:
        guard.waiting = False


def _collect(plan: _Plan, runner: Runner, store: Store, tally: _Tally,
             log: Callable[[str], None], progress: Progress,
             guard: Optional["_InterruptGuard"] = None) -> None:
    """Wait for at least one task; store what finished, record what failed."""
    for fut in _wait(runner, plan, guard):
        k = plan.in_flight.pop(fut)
        try:
            result, err, info = fut.result()
        except Exception as exc:  # noqa: BLE001 (worker died, pickling, ...)
            result, err, info = None, repr(exc), {"wall_s": float("nan")}
        if err is not None:
            tally.failed[k] = err
            plan.dead.add(k)
            log(f"{k}  FAILED: {err.strip().splitlines()[-1]}")
        else:
            _store_result(plan, store, k, result, info, tally, log)
        progress.update(plan.by_key[k].kind)


class _InterruptGuard:
    """SIGINT while a sweep runs: remembered, then raised as KeyboardInterrupt.

    Python's own handler raises KeyboardInterrupt wherever the main thread is, and when
    that is inside a finalizer or weakref callback (the garbage collector runs them at
    any moment) the exception is printed as "ignored" and lost: the sweep then carries on
    to the end (seen in about one Ctrl-C in five).  This handler records the signal; it
    raises at once only while the loop is blocked waiting for workers (``waiting``), and
    otherwise the loop raises at its next safe point.  Only installed from the main
    thread, and only over the default handler.
    """

    def __init__(self) -> None:
        self.hit = False
        self.waiting = False
        self._old = None

    def __call__(self, signum, frame) -> None:
        self.hit = True
        if self.waiting:
            raise KeyboardInterrupt

    def __enter__(self) -> "_InterruptGuard":
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._old = signal.signal(signal.SIGINT, self)
        return self

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)

    def check(self) -> None:
        if self.hit:
            raise KeyboardInterrupt


def _loop(plan: _Plan, runner: Runner, fn: Callable, store: Store, limit: int,
          tally: _Tally, log: Callable[[str], None], progress: Progress,
          guard: Optional[_InterruptGuard] = None) -> None:
    while plan.waiting or plan.in_flight:
        if guard is not None:
            guard.check()
        _submit_ready(plan, runner, fn, store, limit, tally)
        if not plan.in_flight:
            if plan.waiting:  # unreachable unless a dependency cycle
                raise ValueError(f"dependency cycle among {plan.waiting[:3]} ...")
            break
        _collect(plan, runner, store, tally, log, progress, guard)


def _execute(plan: _Plan, fn: Callable, store: Store, tally: _Tally,
             log: Callable[[str], None], progress: Progress, executor: Any,
             workers: Optional[int], max_in_flight: Optional[int]) -> None:
    runner = make_runner(executor, workers, store.inherited_handles())
    limit = max_in_flight or 2 * runner.workers
    finished = False
    try:
        progress.set_stage("run")
        with _InterruptGuard() as guard:
            _loop(plan, runner, fn, store, limit, tally, log, progress, guard)
            guard.check()
        finished = True
    finally:
        runner.close(cancel=not finished)


# --------------------------------------------------------------------------- entry
def run_sweep(tasks: Iterable[Task], fn: Callable, store, *, executor: Any = "process",
              workers: Optional[int] = None, progress: bool = True, quiet: bool = False,
              raise_on_failure: bool = False, desc: str = "sweep",
              max_in_flight: Optional[int] = None, log: Optional[Callable] = None,
              progress_interval: float = 15.0) -> SweepReport:
    """Run every task not yet intact in ``store``, writing each result as it finishes.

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
        See :mod:`granstoch.workflow.executors` (default ``"process"``).
    workers : int, optional
        Worker processes (default: number of CPUs).
    progress : bool
        Show progress: a tqdm bar on a terminal, plain lines every
        ``progress_interval`` seconds otherwise (on stderr).
    quiet : bool
        No progress and no per-task lines (for scripts).
    raise_on_failure : bool
        Raise :class:`SweepError` at the end if any task failed.
    desc : str
        Name shown in the progress report.
    max_in_flight : int, optional
        Cap on submitted-but-unfinished tasks (default ``2 * workers``).
    log : callable, optional
        Receives each per-task line (default: written above the progress bar).
    progress_interval : float
        Seconds between plain progress lines when stderr is not a terminal.

    Returns
    -------
    SweepReport
        Frozen; ``.ok`` is False when tasks failed or were blocked.

    Raises
    ------
    StoreLockedError
        Another live process owns the store.
    KeyboardInterrupt
        Ctrl-C: the workers are stopped first; every finished task is stored.
    """
    t_start = time.perf_counter()
    by_key = _index(tasks)
    own_store = not isinstance(store, Store)
    if own_store:
        store = Store(store, mode="w")
    try:
        store.check_owner()
        report = _run(by_key, fn, store, t_start, executor=executor, workers=workers,
                      progress=progress and not quiet, quiet=quiet, desc=desc,
                      max_in_flight=max_in_flight, log=log, interval=progress_interval)
    finally:
        if own_store:
            store.close()
    if raise_on_failure and not report.ok:
        first = next(iter(report.failed.values()), "")
        raise SweepError(f"{len(report.failed)} task(s) failed, {len(report.blocked)} "
                         f"blocked; first failure:\n{first}")
    return report


def _run(by_key: Dict[str, Task], fn: Callable, store: Store, t_start: float, *,
         executor: Any, workers: Optional[int], progress: bool, quiet: bool, desc: str,
         max_in_flight: Optional[int], log: Optional[Callable], interval: float
         ) -> SweepReport:
    bar = Progress(len(by_key), 0, desc, enabled=progress, interval=interval,
                   kinds=_kind_totals(by_key))
    log = _default_log(log, quiet, bar)
    try:
        bar.set_stage("verify stored tasks")
        damaged = _verify_stored(store, by_key, log)
        complete = set(k for k in by_key if k in store) | \
            set(r for t in by_key.values() for r in t.requires if r in store)
        _check_requirements(by_key, complete)
        skipped = [k for k in by_key if k in complete]
        for k in skipped:
            bar.set_done(by_key[k].kind, 1)
        bar.update(None, len(skipped))
        tally = _Tally(skipped=skipped, damaged=damaged)
        plan = _Plan(by_key, complete, [k for k in by_key if k not in complete])
        if plan.waiting:
            _execute(plan, fn, store, tally, log, bar, executor, workers, max_in_flight)
    finally:
        bar.close()
    return tally.freeze(t_start)
