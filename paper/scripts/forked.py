"""Independent jobs in forked worker processes (the figures of one analysis).

A job is a callable without arguments that returns something picklable; the workers are
forked, so the jobs (and whatever they close over, e.g. an analysis object that does not
pickle) are inherited, never sent.  Where ``fork`` is not available the jobs run here.
"""
import argparse
import concurrent.futures as cf
import multiprocessing as mp

_JOBS = None     # the jobs of the running pool, inherited by its forked workers


def positive_int(text):
    """argparse type: an integer >= 1 (the message names the value)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _run(k):
    return _JOBS[k]()


def run_jobs(jobs, workers, first=None):
    """Results of ``jobs`` (in their order).  With ``workers`` > 1 they run in that many
    forked processes, started in the order ``first`` (indices, e.g. most expensive
    first; default the jobs' order); otherwise one after the other, in the jobs' order."""
    global _JOBS
    jobs = list(jobs)
    if workers <= 1 or len(jobs) < 2 or "fork" not in mp.get_all_start_methods():
        return [job() for job in jobs]
    first = list(range(len(jobs))) if first is None else list(first)
    if sorted(first) != list(range(len(jobs))):
        raise ValueError(f"first must be a permutation of the {len(jobs)} job indices, "
                         f"got {first!r}")
    _JOBS = jobs
    try:
        with cf.ProcessPoolExecutor(min(workers, len(jobs)),
                                    mp_context=mp.get_context("fork")) as ex:
            futures = {k: ex.submit(_run, k) for k in first}
            return [futures[k].result() for k in range(len(jobs))]
    finally:
        _JOBS = None
