"""granstoch.engine.core: the spatial order of the engine's particles, springs loaded."""
import os
import platform

import numpy as np
import pytest

from granstoch._core._engine import cell_order
from granstoch.engine.core import spatial_order


def _argsort_reference(pos, box, nc):
    """The serpentine cell key by numpy (floor, Python modulo), stably argsorted."""
    c = np.floor(pos / box * nc).astype(np.int64) % nc
    cx = np.where(c[:, 1] % 2 == 0, c[:, 0], nc - 1 - c[:, 0])
    return np.argsort(c[:, 1] * nc + cx, kind="stable")


@pytest.mark.parametrize("spread", [1.0, 3.0])
def test_cell_order_is_the_stable_argsort_of_the_serpentine_key(spread):
    """Inside the box and, with spread 3, far outside it on both sides (unwrapped
    positions): the compiled counting sort gives numpy's permutation."""
    rng = np.random.default_rng(11)
    box, nc = 17.3, 8
    pos = rng.uniform(-(spread - 1) * box, spread * box, (3000, 2))
    pos[:5] = [[0.0, 0.0], [box, box], [-box, 2 * box], [box / nc, 0.0], [-1e-300, 0.0]]
    perm = cell_order(np.ascontiguousarray(pos), box, nc)
    assert np.array_equal(perm, _argsort_reference(pos, box, nc))
    assert np.array_equal(spatial_order(pos, box, cell=box / nc), perm)
    assert np.array_equal(np.sort(perm), np.arange(len(pos)))


def _sheared_frictional(n=400, seed=3):
    """A dense random frictional packing after 60 MD steps: every contact has a spring,
    some of them across the periodic boundary."""
    from granstoch.engine.md import run_nve
    from granstoch.engine.packing import Packing
    from granstoch.engine.scene import Scene

    rng = np.random.default_rng(seed)
    scene = Scene.preset("BN", n=n)
    r = np.where(np.arange(n) % 2 == 0, 0.5 / 1.2, 0.7 / 1.2)
    box = np.sqrt(np.pi * np.sum(r ** 2) / 0.9)
    p = Packing(rng.uniform(0, box, (n, 2)), r, box, scene=scene,
                velocities=rng.normal(0, 1e-2, (n, 2)), omegas=np.zeros(n))
    return run_nve(p, 60).packing


@pytest.mark.parametrize("sort", [True, False])
def test_springs_round_trip_through_the_engine(sort):
    from granstoch.engine.core import Engine

    p = _sheared_frictional()
    pairs, springs = p.history
    box = p.box
    d = p.positions[pairs[:, 1]] - p.positions[pairs[:, 0]]
    assert len(pairs) > 300 and np.any(np.abs(d) > box / 2)   # boundary springs too
    # a pair far apart (not in the list) gets a spring: it is dropped, not put elsewhere
    sep = np.linalg.norm((p.positions - p.positions[0] + box / 2) % box - box / 2, axis=1)
    far = int(np.argmax(sep))
    assert sep[far] > 5 and not any((pairs == [0, far]).all(1))
    q = p.replace(history=(np.concatenate([pairs, [[0, far]]]),
                           np.concatenate([springs, [[1e-3, -1e-3]]])))
    got_pairs, got_springs = Engine(q, 1, sort=sort).history()
    got = {(int(i), int(j)): tuple(y) for (i, j), y in zip(got_pairs, got_springs)}
    want = {(int(i), int(j)): tuple(y) for (i, j), y in zip(pairs, springs)}
    assert got == want


def test_springs_with_bad_ids_raise():
    from granstoch._core._engine import Engine as CoreEngine

    n = 4
    pos = np.array([[1.0, 1.0], [1.9, 1.0], [5.0, 5.0], [5.9, 5.0]])
    args = (pos, np.zeros((n, 2)), np.full(n, 0.5), np.ones(n), 10.0, 1.0, 0.1, 0.5, 0.1,
            0.5, True, 0.2, 1)
    with pytest.raises(ValueError, match=r"hist_pairs must be particle ids in \[0, 4\)"):
        CoreEngine(*args, hist_pairs=np.array([[0, 4]]), hist_springs=np.zeros((1, 2)))
    with pytest.raises(ValueError, match="one K"):
        CoreEngine(*args, hist_pairs=np.array([[0, 1]]), hist_springs=np.zeros((2, 2)))


def _brute_list(pos, r, box, skin):
    """Set of (i, j, sx, sy), j > i, with |x_j + s L - x_i| < R_i + R_j + skin."""
    out = set()
    n = len(r)
    for i in range(n):
        for sx in (-1, 0, 1):
            for sy in (-1, 0, 1):
                d = pos + np.array([sx, sy]) * box - pos[i]
                hit = np.einsum("ij,ij->i", d, d) < (r[i] + r + skin) ** 2
                out.update((i, int(j), sx, sy) for j in np.flatnonzero(hit) if j > i)
    return out


@pytest.mark.parametrize("n, phi, poly", [(300, 0.85, False), (700, 0.6, True),
                                          (40, 0.3, False), (6, 0.5, False)])
def test_list_build_scalar_and_simd_scans_agree_and_match_brute_force(n, phi, poly):
    # the AVX2 and AVX-512 scans (those this CPU has) must give the scalar scan's list
    # slot for slot (the force sums run in list order), and all the pairs of an O(N^2)
    # reference
    from granstoch._core._engine import Engine as CoreEngine, simd_scan

    rng = np.random.default_rng(n)
    r = rng.uniform(0.15, 0.5, n) if poly else np.where(np.arange(n) % 2, 0.5, 0.35)
    box = float(np.sqrt(np.pi * np.sum(r ** 2) / phi))
    pos = rng.uniform(0, box, (n, 2))
    pos[: n // 10] = rng.uniform(0, 1e-9, (n // 10, 2)) % box   # near the corner
    skin = 0.2
    had = simd_scan()
    lists = []
    try:
        for kind in ("scalar", "avx2", "avx512"):
            if simd_scan(kind) != kind:
                continue        # not on this CPU
            e = CoreEngine(pos, np.zeros((n, 2)), r, np.ones(n), box, 1.0, 0.0, 0.0,
                           0.0, 0.0, False, skin, 1)
            lists.append(e.list_arrays())
            wrapped = np.asarray(e.positions)
            # a list of exactly its pairs' slots: the last rows have no spare slots
            # for the vector passes' full stores and take the scalar loop
            e.reserve(e.n_pairs)
            e.build_now()
            assert e.capacity == e.n_pairs
            lists.append(e.list_arrays())
    finally:
        simd_scan(had)
    a = lists[0]
    for b in lists[1:]:
        for k in a:
            assert np.array_equal(a[k], b[k]), k
    rows = np.repeat(np.arange(n), np.diff(a["start"]))
    assert np.array_equal(a["prow"], rows)
    got = {(int(i), int(j), int(sx), int(sy))
           for i, j, (sx, sy) in zip(rows, a["nbr"], a["sh"])}
    assert len(got) == len(rows) and len(rows) > 0
    assert got == _brute_list(wrapped, r, box, skin)


@pytest.mark.parametrize("min_overlap", [0.0, 0.02])
def test_contact_pairs_match_brute_force(min_overlap):
    # the listed contacts (the rigidity test's input) against all pairs by numpy
    from granstoch._core._engine import Engine as CoreEngine

    rng = np.random.default_rng(11)
    n = 500
    r = rng.uniform(0.3, 0.5, n)
    box = float(np.sqrt(np.pi * np.sum(r ** 2) / 0.88))
    pos = rng.uniform(0, box, (n, 2))
    e = CoreEngine(pos, np.zeros((n, 2)), r, np.ones(n), box, 1.0, 0.0, 0.0, 0.0, 0.0,
                   False, 0.2, 1)
    ci, cj = e.contact_pairs(min_overlap)
    want = set()
    for i in range(n):
        d = (pos - pos[i] + box / 2) % box - box / 2
        ov = r[i] + r - np.sqrt(np.einsum("ij,ij->i", d, d))
        want.update((i, int(j)) for j in np.flatnonzero(ov > min_overlap) if j > i)
    got = set(zip(ci.tolist(), cj.tolist()))
    assert len(got) == len(ci) and len(want) > 100
    assert got == want


def test_heap_pad_arguments():
    # the engine keeps freed heap (glibc's M_TOP_PAD); bad values name themselves
    import os
    import platform
    import subprocess
    import sys

    from granstoch._core._engine import keep_heap

    with pytest.raises(ValueError, match="got -1"):
        keep_heap(-1)
    with pytest.raises(ValueError, match="got 4096"):
        keep_heap(4096)
    if platform.libc_ver()[0] == "glibc":
        assert keep_heap(16) is True
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TOP_PAD_"}
    env["GRANSTOCH_HEAP_PAD_MIB"] = "lots"
    out = subprocess.run([sys.executable, "-c", "import granstoch"], env=env,
                         capture_output=True, text=True)
    assert out.returncode != 0
    assert "GRANSTOCH_HEAP_PAD_MIB must be an integer number of MiB, got 'lots'" in out.stderr


_FAULTS_OF_A_SECOND_ENGINE = """
import resource, numpy as np
from granstoch._core._engine import Engine
rng = np.random.default_rng(0)
n = 40000
r = np.where(rng.random(n) < 0.5, 0.5, 0.7) / 1.2
box = float(np.sqrt(np.pi * np.sum(r ** 2) / 0.84))
args = (rng.uniform(0, box, (n, 2)), np.zeros((n, 2)), r, np.ones(n), box, 1.0, 0.2,
        0.5, 0.05, 0.0, False, 0.2, 1)
e = Engine(*args)
del e
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
e = Engine(*args)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")
def test_a_second_engine_reuses_the_first_ones_pages():
    """With the heap pad (the default) glibc's mmap and trim thresholds are raised, so
    an engine built after another of the same size gets the pages the first left
    (about 6 MB of buffers at N = 40000, every one above glibc's 128 KiB mmap
    threshold); GRANSTOCH_HEAP_PAD_MIB=0 leaves glibc's defaults, and it faults them in
    afresh."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items()
           if not k.startswith("MALLOC_") and k != "GRANSTOCH_HEAP_PAD_MIB"}

    def faults(**extra):
        out = subprocess.run([sys.executable, "-c", _FAULTS_OF_A_SECOND_ENGINE],
                             env={**env, **extra}, capture_output=True, text=True,
                             check=True)
        return int(out.stdout.split()[-1])

    kept, fresh = faults(), faults(GRANSTOCH_HEAP_PAD_MIB="0")
    assert fresh > 500          # 4 KiB pages (fewer where huge pages back them)
    assert kept < fresh / 10


def test_build_wraps_positions_as_the_floor_formula():
    # the build's vector pass (inside the box) and scalar pass (outside) together give
    # x - floor(x / L) L, minus L where that rounds up to L, bit for bit (signed zeros
    # included), here against numpy's elementwise arithmetic
    from granstoch._core._engine import Engine as CoreEngine

    rng = np.random.default_rng(5)
    n, box = 400, 30.0
    pos = rng.uniform(-2.5 * box, 3.5 * box, (n, 2))
    pos[:200] = rng.uniform(0, box, (200, 2))
    pos[:8, 0] = [-0.0, 0.0, -1e-17, -1e-300, box, np.nextafter(box, 0), 2 * box, -box]
    r = np.full(n, 0.3)
    e = CoreEngine(pos, np.zeros((n, 2)), r, np.ones(n), box, 1.0, 0.0, 0.0, 0.0, 0.0,
                   False, 0.2, 1)
    want = pos - np.floor(pos / box) * box
    want = np.where(want >= box, want - box, want)
    got = np.asarray(e.positions)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    assert ((got >= 0) & (got < box)).all()


def test_all_finite_names_every_state_array():
    from granstoch.engine.core import Engine
    from granstoch.engine.packing import Packing
    from granstoch.engine.scene import Scene

    n = 64
    rng = np.random.default_rng(2)
    for name in ("BL", "BN"):
        scene = Scene.preset(name, n=n)
        om = np.zeros(n) if scene.frictional else None
        p = Packing(rng.uniform(0, 20, (n, 2)), np.full(n, 0.5), 20.0, scene=scene,
                    omegas=om)
        e = Engine(p)
        assert e.is_finite()
        v = np.zeros((n, 2))
        v[n - 1, 1] = np.inf
        e.set_state(velocities=v)
        assert not e.is_finite()
        e.set_state(velocities=np.zeros((n, 2)))
        assert e.is_finite()
        if scene.frictional:
            w = np.zeros(n)
            w[7] = np.nan
            e.set_state(omegas=w)
            assert not e.is_finite()


def _avx2_available():
    from granstoch._core._engine import avx2_loops
    had = avx2_loops()
    ok = avx2_loops(True)
    avx2_loops(had)
    return ok


def _each_avx2_loops(fn):
    """fn() with the reference loops, then with their AVX2 forms (and, on a CPU with
    AVX-512, with the frictionless pair loop eight pairs at a time as well)."""
    from granstoch._core._engine import avx2_loops, x8_pair_loop
    had, had8 = avx2_loops(), x8_pair_loop()
    try:
        out = []
        for on, x8 in ((False, False), (True, False), (True, True)):
            assert avx2_loops(on) == on
            if x8_pair_loop(x8) != x8:
                continue        # no AVX-512 here
            out.append(fn())
        return out
    finally:
        avx2_loops(had)
        x8_pair_loop(had8)


def _all_same(values, key=lambda v: v):
    return all(key(v) == key(values[0]) for v in values[1:])


def _each_pull(fn):
    """fn() with the scatter, then with the pull form of the force pass."""
    from granstoch._core._engine import pull_scatter
    had = pull_scatter()
    try:
        out = []
        for on in (False, True):
            assert pull_scatter(on) == on
            out.append(fn())
        return out
    finally:
        pull_scatter(had)


def _state_bytes(p):
    h = p.history
    arrays = [p.positions, p.velocities, p.radii]
    if p.omegas is not None:
        arrays.append(p.omegas)
    if h is not None:
        arrays += [h[0], h[1]]
    return [np.ascontiguousarray(a).tobytes() for a in arrays]


def _cpuinfo():
    """(vendor, flags) of the first CPU in /proc/cpuinfo; None where there is none."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return None
    vendor = flags = None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "vendor_id" and vendor is None:
            vendor = value.strip()
        elif key.strip() == "flags" and flags is None:
            flags = set(value.split())
    return (vendor, flags) if vendor and flags is not None else None


def _loops_with_env(value):
    """avx2_loops() at import in a fresh interpreter with GRANSTOCH_PAIR_LOOPS=value
    (unset for None); the finished process."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "GRANSTOCH_PAIR_LOOPS"}
    if value is not None:
        env["GRANSTOCH_PAIR_LOOPS"] = value
    return subprocess.run(
        [sys.executable, "-c",
         "from granstoch._core._engine import avx2_loops; print(avx2_loops())"],
        capture_output=True, text=True, env=env)


@pytest.mark.skipif(_cpuinfo() is None, reason="no /proc/cpuinfo to read the CPU from")
def test_the_default_loops_follow_the_cpu():
    # the hand-written AVX2 loops by default where the compiler's are slower: a CPU
    # with AVX2 but no AVX-512 (its loops run one pair at a time) and an AMD CPU with
    # AVX-512 (its loops gather; 1.16-1.41x slower on a Zen 4); the compiler's loops
    # on an Intel CPU with AVX-512 and wherever AVX2 is missing.  Read from
    # /proc/cpuinfo here, in a fresh interpreter (the setting of import time)
    vendor, flags = _cpuinfo()
    want = "avx2" in flags and ("avx512f" not in flags or vendor == "AuthenticAMD")
    out = _loops_with_env(None)
    assert out.returncode == 0, out.stderr
    got = out.stdout.strip()
    assert got == str(want), (vendor, sorted(f for f in flags if f.startswith("avx")))


def test_pair_loops_environment_variable_overrides_the_cpu_choice():
    # "compiler" takes the reference loops whatever the CPU; "avx2" the AVX2 forms
    # where the CPU has AVX2 (else a clear error); anything else names itself
    out = _loops_with_env("compiler")
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr
    out = _loops_with_env("avx2")
    if _avx2_available():
        assert out.returncode == 0 and out.stdout.strip() == "True", out.stderr
    else:
        assert out.returncode != 0 and "no AVX2" in out.stderr
    out = _loops_with_env("fastest")
    assert out.returncode != 0
    assert "GRANSTOCH_PAIR_LOOPS" in out.stderr and "'fastest'" in out.stderr


def _random_bl(rng, n):
    """A random (unrelaxed, overlapping) BL packing of n disks at phi = 0.88 with
    velocities: pairs across the box edges, contacts and gaps in the list."""
    from granstoch.engine.packing import Packing
    from granstoch.engine.scene import Scene
    r = rng.uniform(0.3, 0.6, n)
    box = float(np.sqrt(np.pi * np.sum(r ** 2) / 0.88))
    pos = rng.uniform(0, box, (n, 2))
    vel = rng.normal(0, 3e-2, (n, 2))
    return Packing(pos, r, box, scene=Scene.preset("BL", n=n), velocities=vel)


def _damped_md(bl, steps=150):
    """Damped-law MD with background damping (the fused second kick and drift with
    gam > 0) straight on an engine; the packing after it."""
    from granstoch.engine.core import Engine, Mode, time_step
    e = Engine(bl, 1)
    e.compute_forces(Mode.DAMPED)
    e.run_md(steps, time_step(bl.scene), Mode.DAMPED, damping=0.3)
    return bl.replace(positions=e.positions, velocities=e.velocities)


@pytest.mark.skipif(not _avx2_available(), reason="this CPU has no AVX2")
def test_avx2_loops_give_the_reference_loops_bits():
    """The hand-written AVX2 loops (gs_avx2.h: pair loops four pairs at a time, the
    MD step's second kick and drift two particles a vector) and, where the CPU has
    AVX-512, the frictionless pair loop eight pairs at a time, against the compiler's
    loops, byte for byte: conservative and damped frictionless forces, frictional
    steps with springs that slide (mu small, fast particles) and cross the boundary,
    pair counts not a multiple of 4 or 8 and an odd N (the tails)."""
    import granstoch as gs
    from granstoch.engine.md import run_nve
    from granstoch.engine.packing import Packing
    from granstoch.engine.scene import Scene

    rng = np.random.default_rng(7)
    for n in (37, 500):
        bl = _random_bl(rng, n)
        pos, r, box, vel = bl.positions, bl.radii, bl.box, bl.velocities
        runs = _each_avx2_loops(lambda: run_nve(bl, 150, sample_every=150).packing)
        assert len(runs) >= 2 and _all_same(runs, _state_bytes)
        assert _all_same(_each_avx2_loops(lambda: _damped_md(bl)), _state_bytes)
        fs = _each_avx2_loops(lambda: gs.evaluate_forces(bl)[0])
        assert _all_same(fs, lambda f: f.tobytes()) and np.any(fs[0] != 0)
        # conservative law; damped law, with background damping too
        for relaxer in (gs.FIRE(), gs.DampedMD(), gs.DampedMD(background_damping=0.3)):
            assert _all_same(_each_avx2_loops(
                lambda: relaxer.relax(bl, tol=1e-12, max_steps=300,
                                      raise_on_failure=False,
                                      require_jammed=False).packing), _state_bytes)
        scene = Scene.preset("BN", n=n).replace(mu=0.05)
        bn = Packing(pos, r, box, scene=scene, velocities=vel,
                     omegas=rng.normal(0, 5e-2, n))
        runs = _each_avx2_loops(lambda: run_nve(bn, 150).packing)
        assert runs[0].history is not None and len(runs[0].history[0]) > n // 2
        assert _all_same(runs, _state_bytes)
        relaxer = gs.DampedMD(background_damping=0.3)   # frictional half steps, gam > 0
        assert _all_same(_each_avx2_loops(lambda: relaxer.relax(
            bn, tol=1e-12, max_steps=300, raise_on_failure=False,
            require_jammed=False).packing), _state_bytes)


def test_the_pull_form_gives_the_scatters_bits():
    """The one-thread frictionless force pass in its pull form (each particle collects
    its pairs' forces in a register, engine_kernels.h gs_pull) against the scatter,
    byte for byte: MD with the conservative and the damped law, background damping,
    FIRE (with the kick formed ahead), teams of two and three threads (each thread
    pulls its own particles' forces, gs_forces_own), an odd N and a tiny one; and the
    pull form is what ran (pull_slots > 0)."""
    import granstoch as gs
    from granstoch._core._engine import pull_scatter, set_thread_policy
    from granstoch.engine.core import Engine
    from granstoch.engine.md import run_nve

    rng = np.random.default_rng(11)
    for n in (37, 601):
        bl = _random_bl(rng, n)
        e = Engine(bl, 1)
        assert pull_scatter() and e._core.pull_slots > 0
        pull_scatter(False)
        try:
            assert e._core.pull_slots == 0
        finally:
            pull_scatter(True)
        old = set_thread_policy("fixed")    # the team runs every step of threads=2
        try:
            for threads in (1, 2, 3):
                a, b = _each_pull(lambda: run_nve(bl, 150, threads=threads,
                                                  sample_every=150).packing)
                assert _state_bytes(a) == _state_bytes(b)
            a, b = _each_pull(lambda: gs.FIRE(threads=2).relax(
                bl, tol=1e-12, max_steps=300, raise_on_failure=False,
                require_jammed=False).packing)
            assert _state_bytes(a) == _state_bytes(b)
        finally:
            set_thread_policy(old)

        a, b = _each_pull(lambda: _damped_md(bl))
        assert _state_bytes(a) == _state_bytes(b)
        f0, f1 = _each_pull(lambda: gs.evaluate_forces(bl)[0])
        assert f0.tobytes() == f1.tobytes() and np.any(f0 != 0)
        for relaxer in (gs.FIRE(), gs.DampedMD(background_damping=0.3)):
            a, b = _each_pull(
                lambda: relaxer.relax(bl, tol=1e-12, max_steps=300,
                                      raise_on_failure=False,
                                      require_jammed=False).packing)
            assert _state_bytes(a) == _state_bytes(b)

