"""Workflow layer: tasks with deterministic keys, a dependency-aware scheduler with
executors (serial, process pool, Dask), the resumable, checksummed HDF5 store and its
owner lock.  It knows nothing of the study it runs: task functions are given to it."""

from .tasks import Task, task_seed
from .store import Store, StoreInventory
from .demo import demo_task, demo_tasks
from .scheduler import SweepReport, run_sweep

__all__ = ["Task", "task_seed", "Store", "StoreInventory", "SweepReport", "demo_task",
           "demo_tasks", "run_sweep"]
