"""Worker side of a sweep: run one task, and die with the process that started us.

A worker of a local process pool is started by the sweep's owner.  If the owner is killed
(SIGKILL included) the worker must not live on: it would keep computing for nobody and,
with a lock that a child can hold, block the resume.  :func:`worker_init` therefore

* asks the kernel to SIGKILL the worker when its parent dies (Linux ``prctl
  PR_SET_PDEATHSIG`` through ctypes; a no-op elsewhere),
* starts a watchdog thread that exits the worker when its parent process changes
  (``os.getppid()``: the portable fallback, and a guard for a parent that died before the
  ``prctl`` call),
* closes the descriptors the worker inherited from its owner (the store's lock file), and
* ignores SIGINT: Ctrl-C is handled by the owner, which stops the pool in order (so a
  terminal's Ctrl-C does not print one traceback per worker), and
* takes its share of the cores for OpenMP (``OMP_NUM_THREADS``, unless the user set it):
  with W workers on C cores each task's engine gets C // W threads by default, so a pool
  of one-thread workers is not oversubscribed by engines that would each take every core
  (the engine's ``threads=None`` reads ``OMP_NUM_THREADS``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import socket
import sys
import threading
import time
import traceback
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

from .lock import close_inherited

__all__ = ["worker_init", "call_task", "set_parent_death_signal"]

_PR_SET_PDEATHSIG = 1


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux only).

    Parameters
    ----------
    sig : int
        The signal (default SIGKILL).

    Returns
    -------
    bool
        Whether the request was registered (False off Linux or without libc).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - exotic libc
        return False


def _watch_parent(ppid: int, period: float) -> None:
    while True:
        if os.getppid() != ppid:
            os._exit(70)  # the owner is gone: nobody will read our result
        time.sleep(period)


def worker_init(expected_parent: Optional[int], handles: Sequence[Tuple[int, int, int]],
                period: float = 0.5, threads: Optional[int] = None) -> None:
    """Initializer of every pool worker (see the module docstring).

    Parameters
    ----------
    expected_parent : int or None
        pid of the process that started the worker (the sweep's owner), or None when the
        worker's parent is a fork server (then the parent at start-up is watched).
    handles : sequence of (int, int, int)
        Inherited descriptors to close (``Store.inherited_handles()``).
    period : float
        Watchdog polling period [s].
    threads : int, optional
        OpenMP threads of this worker's tasks: sets ``OMP_NUM_THREADS`` when the
        environment does not set it already.
    """
    if threads is not None and not os.environ.get("OMP_NUM_THREADS"):
        os.environ["OMP_NUM_THREADS"] = str(max(1, int(threads)))
    close_inherited(handles)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # pragma: no cover - not the main thread
        pass
    set_parent_death_signal(signal.SIGKILL)
    ppid = os.getppid()
    if expected_parent is not None and ppid != expected_parent:
        os._exit(70)  # the owner died between our fork and this line
    threading.Thread(target=_watch_parent, args=(ppid, period), daemon=True,
                     name="granstoch-parent-watchdog").start()


def call_task(fn: Callable[[Any, Dict[str, Any]], dict], task: Any,
              inputs: Dict[str, Any]) -> Tuple[Optional[dict], Optional[str], Dict[str, Any]]:
    """Run one task, time it, never let an exception escape unpickled.

    Parameters
    ----------
    fn : callable
        ``fn(task, inputs) -> dict``.
    task : Task
        The task.
    inputs : dict
        Required key -> stored result tree.

    Returns
    -------
    result : dict or None
        The task's result (None when it raised).
    error : str or None
        The traceback text when it raised.
    info : dict
        ``wall_s``, ``cpu_s`` [s], ``host`` and ``pid`` of the worker.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        result = fn(task, inputs)
        if not isinstance(result, dict):
            raise TypeError(f"task function returned {type(result).__name__}, not dict")
        err = None
    except Exception as exc:  # noqa: BLE001 -- reported to the owner
        result, err = None, "".join(traceback.format_exception(type(exc), exc,
                                                                exc.__traceback__))
    info = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "host": socket.gethostname(), "pid": os.getpid()}
    return result, err, info
