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
import hashlib
import json
import math
import os
import re
import socket
import sys
import time
import traceback
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import numpy as np

from .errors import GranstochError
from .scene import Scene
from .store import Store

__all__ = ["Task", "SweepReport", "SweepError", "run_sweep", "task_seed"]


class SweepError(GranstochError, RuntimeError):
    """Some tasks of a sweep failed (see :attr:`SweepReport.failed`)."""


def _canon(value):
    """Canonical JSON-able form (floats as repr so keys are exact)."""
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return [_canon(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _canon(v) for k, v in sorted(value.items())}
    if isinstance(value, (np.floating,)):
        return repr(float(value))
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of a sweep.

    Parameters
    ----------
    kind : str
        What the task does (e.g. ``"prepare"``, ``"compress"``); first part of the key.
    scene : Scene
        The system.
    delta : float
        Nominal distance from jamming ``phi - phi_J`` (a label: the measured value is
        computed from the stored packings and the fitted phi_J).
    dphi : float
        Compression step (0 for tasks that do not compress).
    sample : int
        Independent sample number (sets the random seed, see :func:`task_seed`).
    params : tuple of (str, value) pairs
        Extra JSON-able parameters (tolerances, step counts, ...), sorted by name.
    requires : tuple of str
        Keys of the tasks whose results this task needs.
    """

    kind: str
    scene: Scene
    delta: float = 0.0
    dphi: float = 0.0
    sample: int = 0
    params: Tuple[Tuple[str, Any], ...] = ()
    requires: Tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.kind, str) or not re.match(r"^[A-Za-z0-9]+$", self.kind):
            raise ValueError(f"kind must be alphanumeric, got {self.kind!r}")
        if not isinstance(self.scene, Scene):
            raise TypeError(f"scene must be a granstoch.Scene, got {type(self.scene).__name__}")
        for name in ("delta", "dphi"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if isinstance(self.sample, bool) or not isinstance(self.sample, (int, np.integer)) \
                or self.sample < 0:
            raise ValueError(f"sample must be an int >= 0, got {self.sample!r}")
        object.__setattr__(self, "sample", int(self.sample))
        params = self.params.items() if isinstance(self.params, dict) else self.params
        object.__setattr__(self, "params", tuple(sorted((str(k), v) for k, v in params)))
        object.__setattr__(self, "requires", tuple(self.requires))

    @property
    def param(self) -> dict:
        """The extra parameters as a dict."""
        return dict(self.params)

    def describe(self) -> dict:
        """JSON-able description (what the key hashes)."""
        return {"kind": self.kind, "scene": self.scene.to_dict(), "delta": self.delta,
                "dphi": self.dphi, "sample": self.sample, "params": dict(self.params),
                "requires": list(self.requires)}

    @property
    def key(self) -> str:
        """Deterministic, file-name-safe key: readable prefix + 12 hex digits of SHA-256."""
        blob = json.dumps(_canon(self.describe()), sort_keys=True).encode()
        digest = hashlib.sha256(blob).hexdigest()[:12]
        name = re.sub(r"[^A-Za-z0-9]+", "", self.scene.name) or "scene"
        return (f"{self.kind}-{name}-n{self.scene.n}-d{self.delta:.1e}-s{self.dphi:.0e}"
                f"-k{self.sample}-{digest}").replace("+", "")

    @property
    def seed(self) -> int:
        return task_seed(self.scene.seed, self.sample)


def task_seed(scene_seed: int, sample: int) -> int:
    """Seed of independent sample ``sample`` of a scene (SeedSequence-spread, < 2**31)."""
    ss = np.random.SeedSequence([int(scene_seed), int(sample), 0x67736E])
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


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
                        meta = {"task": json.dumps(_canon(by_key[k].describe())),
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


# ======================================================================================
# The seed's design (Saitoh, Magnanimo & Luding): packings at phi - phi_J in DELTAS,
# compressed by each dphi in DPHIS, several independent samples per scene.
# ======================================================================================

#: Distances from jamming phi - phi_J of the seed (Fig. 4 caption).
DELTAS = (1.2e-1, 4e-2, 1.2e-2, 4e-3, 1.2e-3, 4e-4)
#: Compression steps of the seed.
DPHIS = (4e-4, 4e-5, 4e-6)
#: Seed's Table 2 and Sec. 3.2 (PN amplitudes) values, for comparison only.
SEED_Q = {"BL": (1.13, 1.39), "BN": (1.06, 1.21), "PL": (1.37, 1.79), "PN": (1.19, 1.09)}
SEED_AMPLITUDES = {"PN": {"A_c": 0.39, "B_c": 0.81, "B_v": 1.32, "V_c": 0.30, "V_v": 1.22}}
SEED_JAMMING = {"phi_j": 0.8458, "A": 0.25}


@dataclasses.dataclass(frozen=True)
class SeedDesign:
    """The seed's sweep: which scenes, distances, steps and samples, and how to fit.

    Parameters
    ----------
    scenes : sequence of Scene
    deltas : sequence of float
        Nominal phi - phi_J of the packings (labels; the measured values come from the fitted
        phi_J).  The packings of one sample form a *compression path*: the smallest delta is
        prepared from scratch with the seed's rescaling protocol at mean overlap
        ``A_guess * delta``; every larger delta is reached by compressing the previous packing
        by the difference of the deltas (``path="compress"``, which reuses the expensive
        near-jamming relaxation and makes all packings of a path share one phi_J).
        ``path="scratch"`` prepares every delta independently (the seed's protocol).
    dphis : sequence of float
        Compression steps applied to every packing.
    samples : int
        Independent samples (random placements) per scene; confidence intervals of all
        fitted quantities come from the spread between samples.
    A_guess : float
        Critical amplitude used only to choose the target overlaps (seed: 0.25).
    jamming_fit_max_delta : float
        Packings with nominal delta at most this enter the x_m = A (phi - phi_J) fit.
    scaling_gamma_range : (float, float)
        gamma range of the Eq. 7 fits (seed: 1e-6 .. 5e-3).
    q_gamma_range : (float, float)
        gamma range of the pooled q-Gaussian fits (default: the seed's collapse range
        1e-6 .. 5e-3).  Rearrangement steps (see :data:`REARRANGE_FLIP_FRACTION`) are
        excluded from every fit and listed separately; per-distance fits over all
        non-rearranging steps with gamma <= :data:`WIDE_Q_GAMMA_MAX` are reported beside.
    prepare_kw, compress_kw : dict
        Extra keyword arguments of ``prepare`` and ``Compressor`` (e.g. ``max_steps``).
    label : str
        Shown in every output ("QUICK" for the reduced run).
    """

    scenes: Tuple[Scene, ...]
    deltas: Tuple[float, ...] = DELTAS
    dphis: Tuple[float, ...] = DPHIS
    samples: int = 4
    A_guess: float = 0.25
    path: str = "compress"
    jamming_fit_max_delta: float = 1.3e-2
    scaling_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    q_gamma_range: Tuple[float, float] = (1e-6, 5e-3)
    prepare_kw: Tuple[Tuple[str, Any], ...] = ()
    compress_kw: Tuple[Tuple[str, Any], ...] = ()
    label: str = "FULL"

    def __post_init__(self):
        object.__setattr__(self, "scenes", tuple(self.scenes))
        object.__setattr__(self, "deltas", tuple(sorted(float(d) for d in self.deltas)))
        object.__setattr__(self, "dphis", tuple(float(d) for d in self.dphis))
        for name in ("prepare_kw", "compress_kw"):
            v = getattr(self, name)
            object.__setattr__(self, name, tuple(sorted(dict(v).items())))
        if not self.scenes:
            raise ValueError("scenes must hold at least one Scene")
        if any(d <= 0 for d in self.deltas) or any(d <= 0 for d in self.dphis):
            raise ValueError(f"deltas and dphis must be > 0, got {self.deltas}, {self.dphis}")
        if self.path not in ("compress", "scratch"):
            raise ValueError(f"path must be 'compress' or 'scratch', got {self.path!r}")
        if isinstance(self.samples, bool) or int(self.samples) < 1:
            raise ValueError(f"samples must be >= 1, got {self.samples!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scenes"] = [s.to_dict() for s in self.scenes]
        d["prepare_kw"] = dict(self.prepare_kw)
        d["compress_kw"] = dict(self.compress_kw)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SeedDesign":
        d = dict(d)
        d["scenes"] = tuple(Scene.from_dict(s) for s in d["scenes"])
        for k in ("deltas", "dphis", "scaling_gamma_range", "q_gamma_range"):
            if k in d:
                d[k] = tuple(d[k])
        for k in ("prepare_kw", "compress_kw"):
            if k in d:
                d[k] = tuple(sorted(dict(d[k]).items()))
        return cls(**d)

    # ----------------------------------------------------------------------- tasks
    def prepare_tasks(self, scene: Scene, sample: int) -> List[Task]:
        out: List[Task] = []
        prev: Optional[Task] = None
        for d in self.deltas:
            params = {"A_guess": self.A_guess, "path": self.path, **dict(self.prepare_kw),
                      **{"compress_" + k: v for k, v in self.compress_kw}}
            if self.path == "compress" and prev is not None:
                t = Task("prepare", scene, delta=d, sample=sample,
                         params={**params, "from_delta": prev.delta}, requires=(prev.key,))
            else:
                t = Task("prepare", scene, delta=d, sample=sample, params=params)
            out.append(t)
            prev = t
        return out

    def tasks(self) -> List[Task]:
        """Every task of the sweep: prepare paths first, then the compression steps."""
        out: List[Task] = []
        for scene in self.scenes:
            for s in range(self.samples):
                preps = self.prepare_tasks(scene, s)
                out.extend(preps)
                for p in preps:
                    for dphi in self.dphis:
                        out.append(Task("compress", scene, delta=p.delta, dphi=dphi,
                                        sample=s, params=dict(self.compress_kw),
                                        requires=(p.key,)))
        return out


def _packing_summary(p) -> dict:
    return {"phi": float(p.phi), "x_m": float(p.mean_overlap), "pressure": float(p.pressure),
            "Z": float(p.coordination), "n_contacts": int(p.n_contacts)}


def _compressor(dphi, kw):
    from .compress import Compressor

    return Compressor(dphi, **kw)


def prepare_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="prepare"``: one packing of a sample's compression path."""
    from .prepare import prepare

    p = task.param
    compress_kw = {k[len("compress_"):]: v for k, v in p.items() if k.startswith("compress_")}
    prepare_kw = {k: v for k, v in p.items()
                  if k not in ("A_guess", "path", "from_delta") and not k.startswith("compress_")}
    t0 = time.perf_counter()
    if task.requires:
        parent = inputs[task.requires[0]]["packing"]
        step = task.delta - float(p["from_delta"])
        packing, res = _compressor(step, compress_kw).compress(parent)
        how = f"compressed by {step:.3g} from delta {p['from_delta']:.3g}"
        stage = "compress"
    else:
        scene = task.scene.replace(seed=task.seed)
        packing = prepare(scene, x_target=float(p["A_guess"]) * task.delta, **prepare_kw)
        how = "prepared from scratch"
        stage = "prepare"
        res = None
    wall = time.perf_counter() - t0
    summ = _packing_summary(packing)
    out = {"packing": packing, **summ, "how": how,
           "timing": {stage + "_s": wall},
           "summary": (f"phi={summ['phi']:.6f} x_m={summ['x_m']:.3e} p={summ['pressure']:.3e} "
                       f"Z={summ['Z']:.3f} ({how})")}
    if res is not None:
        out["relax"] = _result_dict(res)
    md = packing.metadata
    out["packing_metadata"] = json.dumps(md, default=str, sort_keys=True)
    return out


def _result_dict(res) -> dict:
    out = {}
    for name in ("converged", "steps", "force_evals", "wall_time", "max_acceleration",
                 "max_velocity", "relaxer"):
        if hasattr(res, name):
            v = getattr(res, name)
            if isinstance(v, (bool, int, float, str, np.generic)):
                out[name] = v.item() if isinstance(v, np.generic) else v
    relax = getattr(res, "relax", None)
    if relax is not None and not out:
        return _result_dict(relax)
    return out


def compress_task(task: Task, inputs: dict) -> dict:
    """Task function of ``kind="compress"``: one step dphi and its overlap transitions."""
    from .transitions import Transitions

    before = inputs[task.requires[0]]["packing"]
    t0 = time.perf_counter()
    after, res = _compressor(task.dphi, task.param).compress(before)
    t1 = time.perf_counter()
    tr = Transitions.from_compression(before, after, dphi=task.dphi)
    t2 = time.perf_counter()
    kind = np.asarray(tr.kind, dtype=np.int8)
    counts = np.bincount(kind, minlength=4)
    flipped = np.asarray(getattr(tr, "flipped", np.zeros(kind.size, bool)), dtype=bool)
    out = {"xi": np.asarray(tr.xi, float), "xi_affine": np.asarray(tr.xi_affine, float),
           "xi_after": np.asarray(tr.xi_after, float), "kind": kind, "flipped": flipped,
           "x_bar": float(tr.x_bar), "phi": float(before.phi), "phi_after": float(after.phi),
           "before": _packing_summary(before), "after": _packing_summary(after),
           "relax": _result_dict(res),
           "timing": {"compress_s": t1 - t0, "triangulate_s": t2 - t1},
           "counts": counts.astype(np.int64)}
    lengths = getattr(tr, "lengths", None)
    if lengths is not None:
        out["lengths"] = np.asarray(lengths, float)
    out["summary"] = (f"E={kind.size} CC/VV/CV/VC={'/'.join(str(int(c)) for c in counts)} "
                      f"flipped={int(flipped.sum())} steps={out['relax'].get('steps', '?')}")
    return out


def pipeline_task(task: Task, inputs: dict) -> dict:
    """Dispatch on ``task.kind`` (the function a seed-design sweep runs)."""
    if task.kind == "prepare":
        return prepare_task(task, inputs)
    if task.kind == "compress":
        return compress_task(task, inputs)
    if task.kind == "demo":
        return demo_task(task, inputs)
    raise ValueError(f"unknown task kind {task.kind!r}")


def run_design(design: SeedDesign, store, **kw) -> SweepReport:
    """Run (or resume) every task of ``design`` into ``store`` (see :func:`run_sweep`)."""
    own = not isinstance(store, Store)
    st = Store(store, mode="w", config={"design": design.to_dict()}) if own else store
    try:
        return run_sweep(design.tasks(), pipeline_task, st, **kw)
    finally:
        if own:
            st.close()


# ======================================================================================
# Analysis of a seed-design store: phi_J, gamma, mean lines, Eq. 7, q-Gaussians, Table 2
# ======================================================================================
def _t_ci(values, level=0.95):
    """Mean and two-sided t confidence interval of independent-sample values."""
    from scipy import stats

    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return float("nan"), (float("nan"), float("nan")), 0
    m = float(v.mean())
    if v.size < 2:
        return m, (float("nan"), float("nan")), 1
    h = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, (m - h, m + h), int(v.size)


def _task_of(record) -> dict:
    return json.loads(record["_meta"]["task"])


@dataclasses.dataclass
class SceneAnalysis:
    """Everything measured for one scene (see :func:`analyse_store`).

    ``steps`` holds one dict per compression step with its arrays (``xi``, ``xi_after``,
    ``xi_affine``, ``kind``), ``gamma`` (from the phi_J of its own sample path), the
    mean-line fit and flags; the other attributes are JSON-able summaries.
    """

    name: str
    scene: dict
    jamming: dict
    jamming_per_sample: list
    packings: list
    steps: list
    scaling: dict
    scaling_per_sample: list
    q: dict
    q_per_sample: list
    q_per_delta: list
    rearranging: list
    checks: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        d = dataclasses.asdict(self)
        d["steps"] = [{k: v for k, v in s.items() if not isinstance(v, np.ndarray)}
                      for s in self.steps]
        return d


#: Upper gamma of the "wide" q fits (per distance, and pooled over all non-rearranging
#: steps) reported beside the pooled fit in the seed's collapse range.
WIDE_Q_GAMMA_MAX = 0.1
#: A step is a *rearrangement step* when more than these fractions of its edges flip or
#: change kind (CV/VC), or when its VV mean line moves against the affine direction
#: (b_v <= 0): the network is then not responding linearly (cpd-sensitivity note, point 4).
REARRANGE_FLIP_FRACTION = 1e-3
REARRANGE_CROSS_FRACTION = 1e-2


def _is_rearranging(step) -> bool:
    e = max(step["n_edges"], 1)
    c = step["counts"]
    return bool(step["n_flipped"] / e > REARRANGE_FLIP_FRACTION
                or (c[2] + c[3]) / e > REARRANGE_CROSS_FRACTION
                or not step["b_v"] > 0)


def _residuals(step, branch):
    from .statistics import scaled_residuals

    return scaled_residuals((step["xi"], step["xi_after"], step["kind"], step["gamma"]),
                            branch)


def analyse_store(store, design: Optional[SeedDesign] = None, *, n_boot: int = 0,
                  min_edges: int = 30) -> dict:
    """Fit everything the seed reports, for every scene of a seed-design store.

    Definitions (what the numbers mean):

    * phi_J and A: least-squares fit of x_m = A (phi - phi_J) over the packings of one
      sample path with nominal delta <= ``design.jamming_fit_max_delta``; the scene's
      value is the mean over samples, its interval the t interval of the sample spread.
    * gamma = dphi / (phi - phi_J) with the phi_J of the step's own sample path;
      ``gamma_err`` propagates that path's phi_J error.
    * mean lines, v_s: :func:`granstoch.statistics.fit_mean_lines` (seed regions: CC by the
      signs of xi and xi', v_s = xi-averaged residual standard deviation).
    * Eq. 7 amplitudes: :func:`granstoch.statistics.fit_scaling` over steps in
      ``design.scaling_gamma_range``, all samples pooled; intervals from the spread of the
      per-sample fits (t interval), never from bootstrap over edges.
    * q_s: ML q-Gaussian of Xi_s/gamma pooled over the steps in ``design.q_gamma_range``
      (each step about its own mean line), all samples pooled; interval from the spread of
      per-sample fits.  Per-delta fits (all non-rearranging steps with gamma <=
      WIDE_Q_GAMMA_MAX) are reported beside (pooling mixes widths).
    * Rearrangement steps (flipped or CV/VC fractions above REARRANGE_*_FRACTION, or
      b_v <= 0) are excluded from all fits and listed separately.
    * B_a = <D>_VV (phi - phi_J) / (2 phi x_bar): the affine VV offset per gamma.

    Returns
    -------
    dict with keys ``design`` (SeedDesign), ``label``, ``scenes`` (name -> SceneAnalysis),
    ``timing`` (stage -> seconds) and ``fit_s``.
    """
    from .jamming import estimate_phi_j
    from .statistics import fit_mean_lines, fit_q_gaussian, fit_scaling

    t_fit0 = time.perf_counter()
    st = store if isinstance(store, Store) else Store(store, mode="r")
    if design is None:
        design = SeedDesign.from_dict(st.manifest["config"]["design"])
    timing = {"prepare_s": 0.0, "compress_s": 0.0, "triangulate_s": 0.0}
    task_wall = {}
    preps: Dict[str, list] = {}
    comps: Dict[str, list] = {}
    wanted = {t.key for t in design.tasks()}
    for key in st.keys():
        if key not in wanted:
            continue
        rec = st.read(key)
        t = _task_of(rec)
        name = t["scene"]["name"]
        for k, v in rec.get("timing", {}).items():
            timing[k] = timing.get(k, 0.0) + float(v)
        task_wall[t["kind"]] = task_wall.get(t["kind"], 0.0) + float(rec["_meta"]["wall_s"])
        (preps if t["kind"] == "prepare" else comps).setdefault(name, []).append((t, rec))
    scenes = {}
    lo_s, hi_s = design.scaling_gamma_range
    lo_q, hi_q = design.q_gamma_range
    for scene in design.scenes:
        name = scene.name
        if name not in preps:
            continue
        # ---- jamming point per sample path
        jam_s, packs = {}, []
        for t, rec in preps[name]:
            packs.append({"sample": t["sample"], "delta": float(t["delta"]),
                          "phi": rec["phi"], "x_m": rec["x_m"], "pressure": rec["pressure"],
                          "Z": rec["Z"]})
        packs.sort(key=lambda r: (r["sample"], r["delta"]))
        jam_rows = []
        for s in sorted({r["sample"] for r in packs}):
            rows = [r for r in packs if r["sample"] == s
                    and r["delta"] <= design.jamming_fit_max_delta * (1 + 1e-9)]
            try:
                jf = estimate_phi_j(phi=[r["phi"] for r in rows], x_m=[r["x_m"] for r in rows])
                jam_s[s] = jf
                jam_rows.append({"sample": s, "phi_j": jf.phi_j, "phi_j_err": jf.phi_j_err,
                                 "A": jf.A, "A_err": jf.A_err, "n_points": jf.n_points})
            except ValueError as exc:
                jam_rows.append({"sample": s, "error": str(exc)})
        pj = _t_ci([r.get("phi_j", np.nan) for r in jam_rows])
        aa = _t_ci([r.get("A", np.nan) for r in jam_rows])
        pooled_jf = None
        try:
            rows = [r for r in packs if r["delta"] <= design.jamming_fit_max_delta * (1 + 1e-9)]
            pooled_jf = estimate_phi_j(phi=[r["phi"] for r in rows], x_m=[r["x_m"] for r in rows])
        except ValueError:
            pass
        jamming = {"phi_j": pj[0], "phi_j_ci": pj[1], "A": aa[0], "A_ci": aa[1],
                   "n_samples": pj[2],
                   "phi_j_sd": float(np.nanstd([r.get("phi_j", np.nan) for r in jam_rows],
                                               ddof=1)) if pj[2] > 1 else float("nan"),
                   "pooled_phi_j": pooled_jf.phi_j if pooled_jf else float("nan"),
                   "pooled_phi_j_err": pooled_jf.phi_j_err if pooled_jf else float("nan"),
                   "pooled_A": pooled_jf.A if pooled_jf else float("nan")}
        for r in packs:
            jf = jam_s.get(r["sample"])
            r["delta_measured"] = r["phi"] - jf.phi_j if jf else float("nan")
        # ---- steps
        steps = []
        for t, rec in comps.get(name, []):
            jf = jam_s.get(t["sample"])
            if jf is None:
                continue
            dist = rec["phi"] - jf.phi_j
            if not dist > 0:
                continue
            dphi = float(t["dphi"])
            gamma = dphi / dist
            step = {"sample": t["sample"], "delta": float(t["delta"]), "delta_measured": dist,
                    "dphi": dphi, "gamma": gamma, "gamma_err": gamma * jf.phi_j_err / dist,
                    "xi": rec["xi"], "xi_after": rec["xi_after"], "xi_affine": rec["xi_affine"],
                    "kind": rec["kind"], "x_bar": rec["x_bar"], "phi": rec["phi"],
                    "n_edges": int(rec["kind"].size),
                    "counts": [int(c) for c in rec["counts"]],
                    "n_flipped": int(np.sum(rec["flipped"])),
                    "Z_before": rec["before"]["Z"], "Z_after": rec["after"]["Z"],
                    "p_before": rec["before"]["pressure"], "p_after": rec["after"]["pressure"],
                    "relax_steps": rec.get("relax", {}).get("steps", -1)}
            vv = step["kind"] == 1
            # affine baseline (Eqs. 4-5): xi_affine - xi = D dphi / (2 phi x_bar), so over VV
            # edges B_a gamma = <D>_VV dphi / (2 phi x_bar), i.e. B_a = <D>_VV (phi - phi_J)
            # / (2 phi x_bar); "affine_shift" is the same mean measured from the stored arrays
            if "lengths" in rec and vv.any():
                step["B_a"] = float(np.mean(rec["lengths"][vv]) * dist
                                    / (2 * rec["phi"] * rec["x_bar"]))
            else:
                step["B_a"] = float("nan")
            step["affine_shift"] = (float(np.mean(step["xi_affine"][vv] - step["xi"][vv]))
                                    / gamma if vv.any() else float("nan"))
            # x_bar must be the mean overlap of the contacts before the step
            step["x_m_before"] = float(rec["before"]["x_m"])
            mf = fit_mean_lines((step["xi"], step["xi_after"], step["kind"], gamma))
            step["fit"] = mf
            for c in ("a_c", "b_c", "v_c", "a_v", "b_v", "v_v"):
                step[c] = getattr(mf, c)
                step[c + "_err"] = mf.errors.get(c, float("nan"))
            step["rearranging"] = _is_rearranging(step)
            steps.append(step)
        steps.sort(key=lambda s: (s["sample"], s["delta"], -s["dphi"]))
        # ---- Eq. 7 scaling: pooled and per sample
        names = ("A_c", "B_c", "B_v", "V_c", "V_v", "A_v")

        def scale(sel):
            sel = [s for s in sel if lo_s <= s["gamma"] <= hi_s and np.isfinite(s["v_c"])
                   and not s["rearranging"]]
            if not sel:
                return None
            return fit_scaling([s["fit"] for s in sel], [s["gamma"] for s in sel],
                               gamma_range=(lo_s, hi_s))

        pooled = scale(steps)
        per_s = []
        for s in sorted({x["sample"] for x in steps}):
            f = scale([x for x in steps if x["sample"] == s])
            if f is not None:
                per_s.append({"sample": s, **{n: getattr(f, n) for n in names},
                              "n_steps": f.n_steps})
        scaling = {"n_steps": pooled.n_steps if pooled else 0}
        # affine baseline B_a over the same steps (per-sample means -> t interval)
        in_s = [x for x in steps if lo_s <= x["gamma"] <= hi_s and not x["rearranging"]]
        ba = [x["B_a"] for x in in_s]
        ba_s = [np.nanmean([x["B_a"] for x in in_s if x["sample"] == k])
                for k in sorted({x["sample"] for x in in_s})]
        scaling["B_a"] = float(np.nanmean(ba)) if ba else float("nan")
        scaling["B_a_sample_mean"], scaling["B_a_ci"], _ = _t_ci(ba_s)
        shifts = np.array([(x["affine_shift"] - x["B_a"]) / x["B_a"] for x in steps
                           if np.isfinite(x["B_a"])])
        xb = np.array([(x["x_bar"] - x["x_m_before"]) / x["x_m_before"] for x in steps])
        ge = np.array([x["gamma_err"] / x["gamma"] for x in steps])
        checks = {"affine_shift_rel_err_max": float(np.max(np.abs(shifts))) if shifts.size
                  else float("nan"),
                  "x_bar_vs_x_m_before_rel_err_max": float(np.max(np.abs(xb))) if xb.size
                  else float("nan"),
                  "gamma_rel_err_from_phi_j_max": float(np.max(ge)) if ge.size else float("nan"),
                  "gamma_rel_err_from_phi_j_median": float(np.median(ge)) if ge.size
                  else float("nan"),
                  "n_rearranging": int(sum(x["rearranging"] for x in steps)),
                  "n_steps": len(steps)}
        for n in names:
            m, ci, k = _t_ci([r[n] for r in per_s])
            scaling[n] = getattr(pooled, n) if pooled else float("nan")
            scaling[n + "_err"] = pooled.errors[n] if pooled else float("nan")
            scaling[n + "_exponent"] = pooled.exponents[n] if pooled else float("nan")
            scaling[n + "_sample_mean"], scaling[n + "_ci"] = m, ci
        # ---- q-Gaussians
        in_q = [s for s in steps if lo_q <= s["gamma"] <= hi_q and not s["rearranging"]]
        # wider selection (every non-rearranging step up to gamma = WIDE_Q_GAMMA_MAX) for the
        # per-distance fits and the "pooled over everything" comparison
        in_w = [s for s in steps if s["gamma"] <= WIDE_Q_GAMMA_MAX and not s["rearranging"]]

        def qfit(sel, branch):
            r = [_residuals(s, branch) for s in sel]
            r = np.concatenate([x for x in r if x.size]) if r else np.empty(0)
            if r.size < min_edges:
                return None
            return fit_q_gaussian(r, n_boot=n_boot, rng=0)

        q = {}
        q_per_sample = []
        samples = sorted({s["sample"] for s in in_q})
        for s in samples:
            row = {"sample": s}
            for b in ("c", "v"):
                f = qfit([x for x in in_q if x["sample"] == s], b)
                row["q_" + b] = f.q if f else float("nan")
                row["V_" + b] = f.V if f else float("nan")
            q_per_sample.append(row)
        for b in ("c", "v"):
            f = qfit(in_q, b)
            m, ci, k = _t_ci([r["q_" + b] for r in q_per_sample])
            q["q_" + b] = f.q if f else float("nan")
            q["V_" + b] = f.V if f else float("nan")
            q["n_" + b] = f.n if f else 0
            q["delta_aic_" + b] = f.delta_aic if f else float("nan")
            q["ks_" + b] = f.ks if f else float("nan")
            q["q_%s_sample_mean" % b], q["q_%s_ci" % b] = m, ci
            q["n_samples"] = k
            q["fit_" + b] = f
        for b in ("c", "v"):
            f = qfit(in_w, b)
            q["q_%s_wide" % b] = f.q if f else float("nan")
            q["n_%s_wide" % b] = f.n if f else 0
        q_delta = []
        for d in sorted({s["delta"] for s in in_w}):
            sel_d = [x for x in in_w if x["delta"] == d]
            row = {"delta": d, "delta_measured": float(np.mean([x["delta_measured"]
                                                                for x in sel_d])),
                   "gammas": sorted({float(f"{x['gamma']:.2e}") for x in sel_d})}
            for b in ("c", "v"):
                f = qfit(sel_d, b)
                row["q_" + b] = f.q if f else float("nan")
                row["V_" + b] = f.V if f else float("nan")
                row["n_" + b] = f.n if f else 0
            q_delta.append(row)
        rearr = [{k: s[k] for k in ("sample", "delta", "dphi", "gamma", "counts", "n_flipped",
                                     "b_v", "v_v")} for s in steps if s["rearranging"]]
        scenes[name] = SceneAnalysis(
            name=name, scene=scene.to_dict(), jamming=jamming, jamming_per_sample=jam_rows,
            packings=packs, steps=steps, scaling=scaling, scaling_per_sample=per_s, q=q,
            q_per_sample=q_per_sample, q_per_delta=q_delta, rearranging=rearr, checks=checks)
    fit_s = time.perf_counter() - t_fit0
    timing["fit_s"] = fit_s
    return {"design": design, "label": design.label, "scenes": scenes, "timing": timing,
            "task_wall_s": task_wall}


# ------------------------------------------------------------------------ Table 2 output
def _fmt(v, ci=None, digits=3):
    if v is None or not np.isfinite(v):
        return "n/a"
    s = f"{v:.{digits}f}"
    if ci is not None and all(np.isfinite(ci)):
        s += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return s


def table2_checks(analysis: dict) -> List[dict]:
    """The qualitative conclusions of the seed's Table 2, evaluated on the measured q's.

    Each check compares pooled q's; ``significant`` says whether the per-sample confidence
    intervals are disjoint (otherwise the ordering is not resolved by the data).
    """
    sc = analysis["scenes"]
    out = []

    def q(name, b):
        a = sc.get(name)
        if a is None:
            return None, None
        return a.q["q_" + b], a.q["q_%s_ci" % b]

    for text, (n1, b1), op, (n2, b2) in [
            ("friction narrows CC tails: q_c^BN < q_c^BL", ("BN", "c"), "<", ("BL", "c")),
            ("friction narrows VV tails: q_v^BN < q_v^BL", ("BN", "v"), "<", ("BL", "v")),
            ("poly-dispersity widens CC tails: q_c^PL > q_c^BL", ("PL", "c"), ">", ("BL", "c")),
            ("poly-dispersity widens VV tails: q_v^PL > q_v^BL", ("PL", "v"), ">", ("BL", "v")),
            ("friction beats poly-dispersity for VV: q_v^PN < q_v^BL", ("PN", "v"), "<",
             ("BL", "v"))]:
        v1, c1 = q(n1, b1)
        v2, c2 = q(n2, b2)
        if v1 is None or v2 is None or not (np.isfinite(v1) and np.isfinite(v2)):
            out.append({"check": text, "status": "not measured"})
            continue
        holds = v1 < v2 if op == "<" else v1 > v2
        sig = bool(np.all(np.isfinite(c1)) and np.all(np.isfinite(c2))
                   and (c1[1] < c2[0] or c2[1] < c1[0]))
        status = ("holds" if holds else "FAILS") + (" (CIs disjoint)" if sig else
                                                     " (not resolved: CIs overlap)")
        out.append({"check": text, "status": status, "holds": bool(holds),
                    "significant": sig, "values": (v1, v2)})
    return out


def write_table2(analysis: dict, outdir, *, stem: str = "table2") -> Dict[str, str]:
    """Write ``<stem>.md``, ``<stem>.csv``, ``analysis.json`` and ``timing.md`` to outdir.

    Returns the paths written (name -> path).  Every file states the run's label (e.g.
    QUICK), the design (N, samples, deltas, dphis) and the seed's values beside ours.
    """
    import csv

    os.makedirs(outdir, exist_ok=True)
    design: SeedDesign = analysis["design"]
    label = analysis["label"]
    sc = analysis["scenes"]
    names = [s.name for s in design.scenes if s.name in sc]
    lines = [f"# Table 2 ({label} run)", ""]
    if label != "FULL":
        lines += [f"**{label}: reduced N and samples; not the seed's scale. Do not quote "
                  f"these numbers as a reproduction.**", ""]
    lines += [
        f"Design: scenes {', '.join(f'{s.name} (N={s.n}, mu={s.mu}, tol={s.tol:g})' for s in design.scenes)}; "
        f"{design.samples} independent samples; phi - phi_J in {list(design.deltas)}; "
        f"dphi in {list(design.dphis)}; path = {design.path}.",
        f"q fitted on steps with {design.q_gamma_range[0]:g} <= gamma <= "
        f"{design.q_gamma_range[1]:g}; Eq. 7 on {design.scaling_gamma_range[0]:g} <= gamma <= "
        f"{design.scaling_gamma_range[1]:g}.  Intervals: 95 % t intervals over independent "
        f"samples (n/a with one sample).", "",
        "## q-indices (ours: pooled fit; mean of per-sample fits [95 % t CI over "
        "samples]; vs seed)", "",
        "| s | " + " | ".join(f"q_s^{n} (ours)" + " | seed" for n in names) + " |",
        "|---|" + "---|---|" * len(names)]
    for b in ("c", "v"):
        row = [b]
        for n in names:
            a = sc[n]
            row.append(_fmt(a.q["q_" + b]) + "; " + _fmt(a.q["q_%s_sample_mean" % b],
                                                         a.q["q_%s_ci" % b]))
            seed = SEED_Q.get(n)
            row.append(f"{seed[0 if b == 'c' else 1]:.2f}" if seed else "-")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "q pooled over every non-rearranging step with gamma <= "
              f"{WIDE_Q_GAMMA_MAX:g} (all distances mixed; cf. notes point 2):", ""]
    for n in names:
        a = sc[n]
        lines.append(f"- {n}: q_c {_fmt(a.q['q_c_wide'])}, q_v {_fmt(a.q['q_v_wide'])} "
                     f"(edges {a.q['n_c_wide']}/{a.q['n_v_wide']}); seed-range fit used "
                     f"{a.q['n_c']}/{a.q['n_v']} edges")
    lines += ["", "## Scaling amplitudes (Eq. 7) and jamming", "",
              "| scene | A_c | B_c | B_v | B_a (affine) | V_c | V_v | A_v | steps | phi_J | A |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        a = sc[n]
        s = a.scaling
        row = [n] + [_fmt(s[k], s[k + "_ci"]) for k in ("A_c", "B_c", "B_v", "B_a", "V_c",
                                                       "V_v", "A_v")]
        row += [str(s["n_steps"]), _fmt(a.jamming["phi_j"], a.jamming["phi_j_ci"], 5),
                _fmt(a.jamming["A"], a.jamming["A_ci"])]
        lines.append("| " + " | ".join(row) + " |")
        seed = SEED_AMPLITUDES.get(n)
        if seed:
            lines.append("| " + n + " (seed) | " + " | ".join(
                f"{seed[k]:.2f}" for k in ("A_c", "B_c", "B_v")) + " | - | " + " | ".join(
                f"{seed[k]:.2f}" for k in ("V_c", "V_v"))
                + f" | ~0 | | {SEED_JAMMING['phi_j']} (PL) | {SEED_JAMMING['A']} (PL) |")
    lines += ["", "V_s here is the amplitude of the standard deviation v_s (Eq. 7), not "
              "the q-Gaussian scale.  B_a = <D>_VV (phi - phi_J) / (2 phi x_bar) is the "
              "affine VV offset per gamma (Eqs. 4-5): B_v < B_a means the relaxation "
              "pulls virtual contacts back against the affine push.", "",
              "## Consistency checks of the measurement", "",
              "| scene | max rel. (mean VV shift of xi_affine - xi)/gamma vs B_a | max rel. "
              "x_bar vs x_m(before) | gamma rel. error from phi_J (median / max) | "
              "rearrangement steps |", "|---|---|---|---|---|"]
    for n in names:
        c = sc[n].checks
        if c:
            lines.append(f"| {n} | {c['affine_shift_rel_err_max']:.1e} | "
                         f"{c['x_bar_vs_x_m_before_rel_err_max']:.1e} | "
                         f"{c['gamma_rel_err_from_phi_j_median']:.2g} / "
                         f"{c['gamma_rel_err_from_phi_j_max']:.2g} | "
                         f"{c['n_rearranging']} of {c['n_steps']} |")
    lines += ["", f"## q per distance from jamming (non-rearranging steps with gamma <= "
              f"{WIDE_Q_GAMMA_MAX:g}; samples and dphi pooled; no interval: one fit each)",
              "",
              "| scene | phi - phi_J nominal | measured | gammas | q_c | q_v | edges c/v |",
              "|---|---|---|---|---|---|---|"]
    for n in names:
        for r in sc[n].q_per_delta:
            lines.append(f"| {n} | {r['delta']:.1e} | {r['delta_measured']:.2e} | "
                         f"{', '.join(f'{g:.1e}' for g in r['gammas'])} | "
                         f"{_fmt(r['q_c'])} | {_fmt(r['q_v'])} | "
                         f"{r['n_c']}/{r['n_v']} |")
    lines += ["", "## Checks (seed's qualitative conclusions)", ""]
    for c in table2_checks(analysis):
        lines.append(f"- {c['check']}: **{c['status']}**")
    lines += ["", "## Seed values outside our 95 % interval", ""]
    for n in names:
        seed = SEED_Q.get(n)
        for i, b in enumerate(("c", "v")):
            ci = sc[n].q["q_%s_ci" % b]
            if seed and np.all(np.isfinite(ci)) and not ci[0] <= seed[i] <= ci[1]:
                lines.append(f"- {n} q_{b}: seed {seed[i]:.2f} outside "
                             f"[{ci[0]:.3f}, {ci[1]:.3f}]")
    lines += ["", f"## Rearrangement steps (flipped > {REARRANGE_FLIP_FRACTION:g} or CV+VC > "
              f"{REARRANGE_CROSS_FRACTION:g} of the edges, or b_v <= 0; excluded from all "
              f"fits)", "",
              "| scene | sample | phi - phi_J | dphi | gamma | CC/VV/CV/VC | flipped | b_v | v_v |",
              "|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        for r in sc[n].rearranging:
            lines.append(f"| {n} | {r['sample']} | {r['delta']:.1e} | {r['dphi']:.0e} | "
                         f"{r['gamma']:.3g} | {'/'.join(map(str, r['counts']))} | "
                         f"{r['n_flipped']} | {r['b_v']:.3g} | {r['v_v']:.3g} |")
    md = os.path.join(outdir, stem + ".md")
    _atomic_text(md, "\n".join(lines) + "\n")
    # csv: one row per scene and quantity
    rows = [["label", "scene", "quantity", "value", "ci_low", "ci_high", "seed"]]
    for n in names:
        a = sc[n]
        for i, b in enumerate(("c", "v")):
            ci = a.q["q_%s_ci" % b]
            seed = SEED_Q.get(n)
            rows.append([label, n, "q_" + b, a.q["q_" + b], ci[0], ci[1],
                         seed[i] if seed else ""])
        for k in ("A_c", "B_c", "B_v", "B_a", "V_c", "V_v", "A_v"):
            ci = a.scaling[k + "_ci"]
            seed = SEED_AMPLITUDES.get(n, {}).get(k, "")
            rows.append([label, n, k, a.scaling[k], ci[0], ci[1], seed])
        for k in ("phi_j", "A"):
            ci = a.jamming[k + "_ci"]
            rows.append([label, n, k, a.jamming[k], ci[0], ci[1], ""])
    csvp = os.path.join(outdir, stem + ".csv")
    import io

    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    _atomic_text(csvp, buf.getvalue())
    # JSON summary and timing
    summary = {"label": label, "design": design.to_dict(),
               "scenes": {n: sc[n].summary() for n in names},
               "checks": table2_checks(analysis), "timing": analysis["timing"],
               "task_wall_s": analysis["task_wall_s"]}
    js = os.path.join(outdir, "analysis.json")
    _atomic_text(js, json.dumps(summary, indent=1, default=_json_default))
    tm = os.path.join(outdir, "timing.md")
    t = analysis["timing"]
    tl = [f"# Run time per stage ({label} run)", "", "| stage | seconds (summed over tasks) |",
          "|---|---|"]
    for k in ("prepare_s", "compress_s", "triangulate_s", "fit_s"):
        tl.append(f"| {k[:-2]} | {t.get(k, 0.0):.1f} |")
    tl.append(f"| total of stages | {sum(t.values()):.1f} |")
    tl += ["", "Task wall time by kind (includes serialisation):", ""]
    for k, v in analysis["task_wall_s"].items():
        tl.append(f"- {k}: {v:.1f} s")
    _atomic_text(tm, "\n".join(tl) + "\n")
    return {"md": md, "csv": csvp, "json": js, "timing": tm}


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if dataclasses.is_dataclass(o):
        return {k: v for k, v in dataclasses.asdict(o).items()
                if not isinstance(v, np.ndarray)}
    return str(o)


def _atomic_text(path, text):
    import tempfile

    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)
