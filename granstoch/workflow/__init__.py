"""Workflow layer: tasks with deterministic keys, a dependency-aware scheduler with
executors (serial, process pool, Dask), and the resumable HDF5 store.  It knows nothing
of the study it runs: task functions are given to it."""

from .tasks import Task, task_seed
from .store import Store
from .scheduler import SweepReport, demo_task, demo_tasks, run_sweep

__all__ = ["Task", "task_seed", "Store", "SweepReport", "demo_task", "demo_tasks",
           "run_sweep"]
