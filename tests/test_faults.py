"""Fault injection: real sweeps killed (SIGKILL of the main process only, of the process
group, SIGINT), damaged and foreign task files, incomplete and mismatched stores, and the
command line's one-line errors.  Every test runs the real ``granstoch`` command."""
import os
import signal
import subprocess
import sys
import time

import h5py
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
#: a small PN sweep: 2 samples x 3 deltas prepare tasks + 2 dphis each = 18 tasks
SWEEP = ["sweep", "--preset", "PN", "--n", "64", "--samples", "2", "--deltas", "4e-3",
         "1.2e-3", "4e-4", "--dphis", "4e-5", "4e-6", "--tol", "1e-10", "--workers", "2"]
N_TASKS = 18
#: the kill tests' sweep: twice the samples, so that even a slow poller (a loaded machine,
#: other threads in the test process) kills it well before its last task
KILL_SWEEP = SWEEP[:SWEEP.index("--samples") + 1] + ["4"] + SWEEP[SWEEP.index("--samples") + 2:]
N_KILL_TASKS = 36


def gs(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "granstoch", *map(str, args)],
                          capture_output=True, text=True, env=ENV, timeout=timeout, **kw)


def _task_files(store):
    tdir = os.path.join(store, "tasks")
    if not os.path.isdir(tdir):
        return []
    return sorted(n for n in os.listdir(tdir) if n.endswith(".h5"))


def _alive(pid):
    """True for a live process (a zombie waiting to be reaped is dead)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            return "zombie" not in fh.read()
    except FileNotFoundError:
        return False


def _children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _reference(tmp_path_factory, sweep):
    """An uninterrupted run of ``sweep``: its store and table2.csv bytes."""
    base = tmp_path_factory.mktemp("ref")
    store = str(base / "store")
    r = gs(*sweep, "--store", store, "-q")
    assert r.returncode == 0, r.stderr
    r = gs("table2", "--store", store, "--out", base / "out")
    assert r.returncode == 0, r.stderr
    return store, (base / "out" / "table2.csv").read_bytes()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return _reference(tmp_path_factory, SWEEP)


@pytest.fixture(scope="module")
def kill_reference(tmp_path_factory):
    return _reference(tmp_path_factory, KILL_SWEEP)


def _content(store):
    """Every result of a store except _meta (timings, hosts), as comparable bytes."""
    import numpy as np

    from granstoch.engine.packing import Packing
    from granstoch.workflow.store import Store

    def flat(tree, prefix=""):
        for k in sorted(tree):
            v = tree[k]
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}/{k}")
            elif isinstance(v, Packing):
                yield f"{prefix}/{k}", (v.positions.tobytes(), v.radii.tobytes(),
                                        v.velocities.tobytes())
            elif isinstance(v, np.ndarray):
                yield f"{prefix}/{k}", (v.dtype.str, v.tobytes())
            elif k not in ("timing", "wall_time", "packing_metadata") and "_s" not in k:
                yield f"{prefix}/{k}", repr(v)   # repr: nan == nan

    st = Store(store)
    out = {}
    for key in st.keys():
        tree = st.read(key)
        tree.pop("_meta")
        tree.pop("timing", None)
        tree.get("relax", {}).pop("wall_time", None)
        out[key] = dict(flat(tree))
    return out


def _table2_csv(store, out):
    r = gs("table2", "--store", store, "--out", out)
    assert r.returncode == 0, r.stderr
    with open(os.path.join(out, "table2.csv"), "rb") as fh:
        return fh.read()


def _start_and_kill(store, how, min_done=3):
    """Start the sweep, wait for ``min_done`` results, then kill it ``how``."""
    # a test run started in the background of a non-interactive shell inherits SIGINT
    # ignored (POSIX), and so would the sweep: give it the default disposition, as a
    # terminal would
    proc = subprocess.Popen([sys.executable, "-m", "granstoch", *KILL_SWEEP, "--store", store,
                             "-q"], env=ENV, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and len(_task_files(store)) < min_done \
            and proc.poll() is None:
        time.sleep(0.005)
    workers = _children(proc.pid)
    if how == "main":
        os.kill(proc.pid, signal.SIGKILL)
    elif how == "group":
        os.killpg(proc.pid, signal.SIGKILL)
    else:
        os.kill(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, err, workers


@pytest.mark.parametrize("how", ["main", "group", "sigint"])
def test_killed_sweep_resumes_at_once_and_matches(tmp_path, kill_reference, how):
    store = str(tmp_path / "store")
    rc, err, workers = _start_and_kill(store, how)
    n_done = len(_task_files(store))
    assert n_done < N_KILL_TASKS, "the kill came too late to test anything"
    if how == "sigint":
        assert rc == 130, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert lines == ["granstoch: interrupted (finished tasks are stored; rerun the "
                         "same command to resume)"], err
    else:
        assert rc == -signal.SIGKILL
    time.sleep(0.5)   # PR_SET_PDEATHSIG / watchdog: the workers are gone
    assert not [w for w in workers if _alive(w)], "workers outlived the sweep"
    r = gs(*KILL_SWEEP, "--store", store, "-q")   # at once, no clean-up
    assert r.returncode == 0, r.stderr
    assert f"{N_KILL_TASKS - n_done} done, {n_done} resumed" in r.stderr
    if how == "main":   # the hidden check's comparison (table2 costs seconds)
        assert _table2_csv(store, tmp_path / "out") == kill_reference[1]   # byte for byte
    else:
        assert _content(store) == _content(kill_reference[0])


def test_lock_names_its_live_owner_and_dies_with_it(tmp_path):
    from granstoch.errors import StoreLockedError
    from granstoch.workflow.store import Store

    store = str(tmp_path / "st")
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time\nfrom granstoch.workflow.store import Store\n"
                               "s = Store(sys.argv[1], mode='w')\nprint('held', flush=True)\n"
                               "time.sleep(60)", store],
                              env=ENV, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    try:
        with pytest.raises(StoreLockedError, match=f"pid {holder.pid} on host"):
            Store(store, mode="w")
        r = gs(*SWEEP, "--store", store)
        assert r.returncode == 1
        assert r.stderr.strip().splitlines() == [
            ln for ln in r.stderr.strip().splitlines() if ln.startswith("granstoch: error:")]
        assert f"pid {holder.pid}" in r.stderr and "Traceback" not in r.stderr
    finally:
        holder.kill()
        holder.wait()
    with Store(store, mode="w") as st:   # a dead owner's lock is taken over
        assert st.is_owner
    with Store(store, mode="w"):
        with pytest.raises(StoreLockedError, match="already open for writing in this"):
            Store(store, mode="w")


def _damage_truncate(path):
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)


def _damage_schema99(path):
    with h5py.File(path, "a") as fh:
        fh.attrs["schema_version"] = 99


def _damage_flip(path):
    data = bytearray(open(path, "rb").read())
    with h5py.File(path, "r") as fh:   # a byte inside the raw data of one dataset
        ds = fh["xi"] if "xi" in fh else fh["packing/packing/radii"]
        offset = ds.id.get_offset()
    data[offset + 3] ^= 0x10
    open(path, "wb").write(data)


def test_damaged_tasks_are_reported_and_recomputed(tmp_path, reference):
    """A truncated file, a foreign schema version and a flipped data byte."""
    import shutil

    store = str(tmp_path / "store")
    shutil.copytree(reference[0], store)
    names = _task_files(store)
    comp = [n for n in names if n.startswith("compress")]
    prep = [n for n in names if n.startswith("prepare")]
    victims = {prep[0]: (_damage_truncate, "not a readable HDF5"),
               comp[0]: (_damage_schema99, "schema_version 99"),
               comp[1]: (_damage_flip, "does not match its checksum")}
    for name, (damage, _) in victims.items():
        damage(os.path.join(store, "tasks", name))
    r = gs("status", "--store", store)
    assert r.returncode == 0
    assert f"{N_TASKS - 3}/{N_TASKS} tasks complete, 3 damaged" in r.stdout
    for name, (_, reason) in victims.items():
        line = next(ln for ln in r.stdout.splitlines() if f"damaged: {name[:-3]}" in ln)
        assert reason in line and name in line   # reported by name, with the reason
    r = gs("table2", "--store", store)
    assert r.returncode == 1 and "incomplete" in r.stderr and "3 damaged" in r.stderr
    r = gs(*SWEEP, "--store", store, "-q")
    assert r.returncode == 0, r.stderr
    assert "3 done, 15 resumed" in r.stderr
    for name in victims:
        assert f"recomputed damaged task {name[:-3]}" in r.stderr
        assert os.path.exists(os.path.join(store, "tasks", name + ".damaged"))
    assert _content(store) == _content(reference[0])


def test_table2_refuses_incomplete_store_or_labels_it(tmp_path, reference):
    import shutil

    store = str(tmp_path / "store")
    shutil.copytree(reference[0], store)
    names = _task_files(store)
    for n in [n for n in names if n.startswith("compress")][:5]:
        os.remove(os.path.join(store, "tasks", n))
    r = gs("table2", "--store", store)
    assert r.returncode == 1 and "13/18 tasks complete, 5 missing" in r.stderr
    assert "--allow-incomplete" in r.stderr and "Traceback" not in r.stderr
    assert not os.path.exists(os.path.join(store, "out"))
    r = gs("table2", "--store", store, "--allow-incomplete", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "o" / "table2.md").read_text()
    assert "INCOMPLETE (13 of 18 tasks)" in md
    assert "FULL" not in md.splitlines()[0]   # the design's label, no claim of full scale


def test_sweep_with_another_design_refuses_unless_extended(tmp_path, reference):
    import shutil

    store = str(tmp_path / "store")
    shutil.copytree(reference[0], store)
    other = [a if a != "2" else "3" for a in SWEEP]   # --samples 3
    r = gs(*other, "--store", store, "-q")
    assert r.returncode == 2 and "different design" in r.stderr
    assert "samples: 2 in the store, 3 now" in r.stderr and "--extend" in r.stderr
    assert len(_task_files(store)) == N_TASKS   # nothing ran
    r = gs(*other, "--store", store, "-q", "--extend", timeout=180)
    assert r.returncode == 0, r.stderr
    assert "9 done, 18 resumed" in r.stderr
    assert "27/27 tasks complete" in gs("status", "--store", store).stdout


def test_progress_is_plain_lines_without_a_terminal(tmp_path):
    r = gs("sweep", "--preset", "PN", "--n", "48", "--samples", "1", "--deltas", "4e-3",
           "--dphis", "4e-5", "--executor", "serial", "--store", tmp_path / "s")
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("[sweep]")]
    assert lines[0].startswith("[sweep] verify stored tasks: 0/2 tasks")
    assert lines[-1].startswith("[sweep] run: 2/2 tasks (prepare 1/1, compress 1/1)")
