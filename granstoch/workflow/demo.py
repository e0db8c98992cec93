"""A cheap deterministic task, for checking executors, resumption and fault handling."""

from __future__ import annotations

import time
from typing import List, Optional, Tuple

import numpy as np

from ..engine.scene import Scene
from .tasks import Task

__all__ = ["demo_task", "demo_tasks"]


def demo_task(task: Task, inputs: dict) -> dict:
    """A cheap deterministic task.

    Draws ``param["size"]`` normal numbers from the task's seed (times ``1 + delta``),
    sleeps ``param["sleep"]`` seconds, and adds the ``values`` of every required task;
    ``param["fail"]`` makes it raise.

    Parameters
    ----------
    task : Task
        The task (``kind="demo"``).
    inputs : dict
        Required key -> result tree.

    Returns
    -------
    dict
        ``values`` (size,) float64, ``total`` float, ``info`` dict and ``summary`` str.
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
    """Chains of :func:`demo_task` tasks, each link requiring the previous one.

    Parameters
    ----------
    n_chains, chain_length : int
        Number of independent chains and tasks per chain.
    size : int
        Values per task.
    sleep : float
        Seconds each task sleeps.
    scene : Scene, optional
        Scene of the tasks (default ``Scene(name="demo", n=2)``).

    Returns
    -------
    list of Task
        ``n_chains * chain_length`` tasks, chain by chain.
    """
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
