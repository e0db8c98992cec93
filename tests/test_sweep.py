"""Sweep machinery: task keys, the store, resumption (SIGKILL included), executors."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from granstoch.engine.packing import Packing
from granstoch.engine.scene import Scene
from granstoch.errors import StoreLockedError
from granstoch.workflow.store import Store
from granstoch.workflow import Task, demo_task, demo_tasks, run_sweep, task_seed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _content(store_path):
    """Every result of a store except _meta (timings, hosts), as plain python."""
    st = Store(store_path)
    out = {}
    for k in st.keys():
        r = st.read(k)
        r.pop("_meta")
        out[k] = r
    return out


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        ra, rb = a[k], b[k]
        assert ra.keys() == rb.keys(), k
        for name in ra:
            if isinstance(ra[name], np.ndarray):
                assert ra[name].dtype == rb[name].dtype
                assert np.array_equal(ra[name], rb[name]), (k, name)  # bit for bit
            else:
                assert ra[name] == rb[name], (k, name)


def test_task_key_deterministic_and_sensitive():
    s = Scene.preset("PN", n=32)
    t = Task("compress", s, delta=4e-3, dphi=4e-5, sample=2, params={"x": 1})
    assert t.key == Task("compress", s, delta=4e-3, dphi=4e-5, sample=2, params={"x": 1}).key
    variants = [Task("prepare", s, 4e-3, 4e-5, 2, {"x": 1}),
                Task("compress", s.replace(mu=0.4), 4e-3, 4e-5, 2, {"x": 1}),
                Task("compress", s.replace(tol=1e-9), 4e-3, 4e-5, 2, {"x": 1}),
                Task("compress", s, 4e-3 * (1 + 1e-12), 4e-5, 2, {"x": 1}),
                Task("compress", s, 4e-3, 4e-6, 2, {"x": 1}),
                Task("compress", s, 4e-3, 4e-5, 3, {"x": 1}),
                Task("compress", s, 4e-3, 4e-5, 2, {"x": 2}),
                Task("compress", s, 4e-3, 4e-5, 2, {"x": 1}, requires=(t.key,))]
    keys = {v.key for v in variants} | {t.key}
    assert len(keys) == len(variants) + 1
    for k in keys:
        assert all(c.isalnum() or c in "._-" for c in k), k
    # independent samples get different seeds, the same sample the same seed
    assert task_seed(0, 1) != task_seed(0, 2) and task_seed(0, 1) == task_seed(0, 1)


def test_task_validation():
    s = Scene(n=4)
    with pytest.raises(ValueError, match="delta"):
        Task("demo", s, delta=-1.0)
    with pytest.raises(ValueError, match="sample"):
        Task("demo", s, sample=-1)
    with pytest.raises(TypeError, match="scene"):
        Task("demo", "PN")
    with pytest.raises(ValueError, match="kind"):
        Task("a b", s)


def test_store_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    pk = Packing(rng.random((6, 2)) * 5, np.full(6, 0.5), 5.0, metadata={"a": 1})
    tree = {"x": rng.random(7), "k": np.arange(3, dtype=np.int8), "f": 1.5, "i": 3,
            "s": "hello", "b": True, "nested": {"y": np.ones((2, 2)), "t": "z"},
            "packing": pk, "names": np.array(["a", "b"]), "none": None}
    with Store(tmp_path / "st", mode="w") as st:
        st.write("t1", tree, {"wall_s": 0.1})
        with pytest.raises(ValueError):
            st.write("bad key/x", tree)
    back = Store(tmp_path / "st").read("t1")
    assert np.array_equal(back["x"], tree["x"]) and back["k"].dtype == np.int8
    assert back["f"] == 1.5 and back["i"] == 3 and back["s"] == "hello" and back["b"] is True
    assert back["nested"]["t"] == "z" and np.array_equal(back["nested"]["y"], np.ones((2, 2)))
    assert back["names"] == ["a", "b"] and "none" not in back
    p2 = back["packing"]
    assert isinstance(p2, Packing)
    assert np.array_equal(p2.positions, pk.positions) and p2.box == 5.0
    assert p2.metadata == {"a": 1}
    assert back["_meta"]["wall_s"] == 0.1 and "numpy" in back["_meta"]["versions"]


def test_store_single_writer_and_stale_files(tmp_path):
    path = tmp_path / "st"
    with Store(path, mode="w") as st:
        with pytest.raises(StoreLockedError):
            Store(path, mode="w")
        st.write("a", {"v": np.ones(2)})
        ro = Store(path, mode="r")
        with pytest.raises(PermissionError):
            ro.write("b", {"v": 1})
    # a half-written file left by a killed writer is not a result and is cleaned up
    stale = path / "tasks" / "b.h5.xyz.tmp"
    stale.write_bytes(b"\x89HDF garbage")
    assert Store(path).keys() == ["a"]
    Store(path, mode="w").close()
    assert not stale.exists()


def test_resume_skips_and_recomputes_only_missing(tmp_path):
    tasks = demo_tasks(3, 3)
    ref = run_sweep(tasks, demo_task, tmp_path / "ref", executor="serial", quiet=True)
    assert ref.ok and len(ref.done) == 9
    again = run_sweep(tasks, demo_task, tmp_path / "ref", executor="serial", quiet=True)
    assert again.done == () and len(again.skipped) == 9
    # delete the middle of one chain: only it is recomputed, from the stored parent
    victim = tasks[4].key
    os.remove(tmp_path / "ref" / "tasks" / (victim + ".h5"))
    before = _content(tmp_path / "ref")
    part = run_sweep(tasks, demo_task, tmp_path / "ref", executor="serial", quiet=True)
    assert part.done == (victim,)
    after = _content(tmp_path / "ref")
    after.pop(victim)
    _assert_same(before, after)
    # the chain is real: a child's values contain its parent's
    st = Store(tmp_path / "ref")
    child, parent = st.read(tasks[4].key), st.read(tasks[3].key)
    rng = np.random.default_rng(tasks[4].seed)
    own = rng.standard_normal(16) * (1 + tasks[4].delta)
    np.testing.assert_allclose(child["values"], parent["values"] + own, rtol=0, atol=1e-15)


def test_failures_block_dependents(tmp_path):
    s = Scene(name="demo", n=2)
    good = Task("demo", s, sample=0)
    bad = Task("demo", s, sample=1, params={"fail": True})
    child = Task("demo", s, delta=0.1, sample=1, requires=(bad.key,))
    lines = []
    rep = run_sweep([good, bad, child], demo_task, tmp_path / "st", executor="serial",
                    log=lines.append, progress=False)
    assert rep.done == (good.key,) and list(rep.failed) == [bad.key]
    assert rep.blocked == (child.key,) and not rep.ok
    assert "asked to fail" in rep.failed[bad.key]
    assert any("FAILED" in ln for ln in lines) and any(good.key in ln for ln in lines)
    assert Store(tmp_path / "st").keys() == [good.key]


_KILL_SCRIPT = textwrap.dedent("""
    import sys
    from granstoch.workflow import demo_task, demo_tasks, run_sweep
    run_sweep(demo_tasks(6, 4, size=2000, sleep=0.08), demo_task, sys.argv[1],
              executor="process", workers=2, quiet=True)
""")


def test_sigkill_then_resume_is_identical(tmp_path):
    tasks = demo_tasks(6, 4, size=2000, sleep=0.08)
    store = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, str(store)], env=env,
                            start_new_session=True)
    deadline = time.time() + 30
    tdir = store / "tasks"
    while time.time() < deadline:
        if tdir.exists() and len([n for n in os.listdir(tdir) if n.endswith(".h5")]) >= 5:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, mid-run
    proc.wait()
    n_done = len(Store(store).keys())
    assert 5 <= n_done < len(tasks), "kill came too late to test anything"
    for name in os.listdir(tdir):  # every file under its final name is a complete result
        if name.endswith(".h5"):
            with h5py.File(tdir / name, "r") as fh:
                assert fh.attrs["complete"]
    rep = run_sweep(tasks, demo_task, store, executor="process", workers=2, quiet=True)
    assert rep.ok and len(rep.skipped) == n_done and len(rep.done) == len(tasks) - n_done
    assert not [n for n in os.listdir(tdir) if n.endswith(".tmp")]
    ref = run_sweep(tasks, demo_task, tmp_path / "ref", executor="serial", quiet=True)
    assert ref.ok
    _assert_same(_content(store), _content(tmp_path / "ref"))


def test_dask_local_cluster_matches_serial(tmp_path):
    distributed = pytest.importorskip("distributed")
    tasks = demo_tasks(2, 3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        rep = run_sweep(tasks, demo_task, tmp_path / "dask", executor=client, quiet=True)
    assert rep.ok and len(rep.done) == 6
    run_sweep(tasks, demo_task, tmp_path / "ser", executor="serial", quiet=True)
    _assert_same(_content(tmp_path / "dask"), _content(tmp_path / "ser"))


def test_progress_bar_and_quiet(tmp_path, capsys):
    tasks = demo_tasks(1, 2)
    run_sweep(tasks, demo_task, tmp_path / "a", executor="serial", quiet=True)
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == ""
    run_sweep(tasks, demo_task, tmp_path / "b", executor="serial", progress=True)
    cap = capsys.readouterr()
    assert "total=" in cap.out + cap.err and "2/2" in cap.err


def _worker_threads(task, inputs):
    from granstoch._core._engine import auto_threads
    return {"omp": os.environ.get("OMP_NUM_THREADS"), "auto": auto_threads(1 << 20)}


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="no affinity mask")
def test_pool_workers_share_the_cores(monkeypatch):
    """W workers on C cores: each worker's engines default to C // W threads (at least
    1), through OMP_NUM_THREADS, unless the user set it."""
    from granstoch.workflow.executors import PoolRunner
    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    for workers in (1, 2, cores + 1):
        r = PoolRunner(workers)
        try:
            res, err, _ = r.submit(_worker_threads, None, {}).result(timeout=60)
        finally:
            r.close()
        assert err is None
        share = max(1, cores // workers)
        assert res["omp"] == str(share), workers
        # the engine's default follows the share (auto_threads(2**20): the cap of one
        # thread per 2048 particles does not bind)
        from granstoch._core._engine import openmp_enabled
        assert res["auto"] == (min(64, share) if openmp_enabled() else 1), workers
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    r = PoolRunner(2)
    try:
        res, err, _ = r.submit(_worker_threads, None, {}).result(timeout=60)
    finally:
        r.close()
    assert res["omp"] == "7"           # the user's setting wins


def test_dask_local_cluster_workers_share_the_cores(monkeypatch):
    """executor="dask" starts a LocalCluster whose worker processes get their share of
    the cores for OpenMP, as the process pool's do (distributed itself sets
    OMP_NUM_THREADS=1 in its workers: one worker must get every core)."""
    pytest.importorskip("distributed")
    from granstoch.workflow.executors import _usable_cpus, make_runner
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    r = make_runner("dask", workers=1)
    try:
        fut = r.submit(lambda task, inputs: {"omp": os.environ.get("OMP_NUM_THREADS")},
                       None, {})
        res, err, _ = fut.result(timeout=120)
    finally:
        r.close()
    assert err is None
    assert res["omp"] == str(_usable_cpus())
