"""Multi-threaded engine: every thread count gives the one-thread bits.

The team kernels (granstoch/_core/gs_threads.h) give every thread a range of particles
whose forces it computes alone, in the order of the one-thread scatter: the pairs of
earlier rows that end there (recomputed without springs; with springs evaluated by
their owner before a barrier), then its own rows;
FIRE's lane sums are formed by every thread from per-particle terms.  So the results must be *equal*, not
close, for 1, 2 and 3 threads, with the team forced ("fixed") and with the timed choice
("auto"), and two runs with the same count must agree too.
"""
import os

import numpy as np
import pytest

import granstoch as gs
from granstoch._core._engine import (AUTO_MIN_PARTICLES, PARTICLES_PER_THREAD, Engine,
                                     auto_threads, openmp_enabled, resolve_threads,
                                     set_thread_policy, usable_cores)

pytestmark = pytest.mark.skipif(not openmp_enabled(), reason="built without OpenMP")


@pytest.fixture
def policy():
    old = set_thread_policy("auto")
    yield set_thread_policy
    set_thread_policy(old)


@pytest.fixture(scope="module")
def bl():
    return gs.prepare(gs.Scene.preset("BL", n=400, seed=3, tol=1e-10), x_target=1e-3,
                      threads=1)


@pytest.fixture(scope="module")
def pn():
    return gs.prepare(gs.Scene.preset("PN", n=300, seed=5), x_target=4e-3, threads=1)


def _state(p):
    return [p.positions, p.velocities, p.radii] + ([p.omegas] if p.omegas is not None
                                                   else [])


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_state(a), _state(b)))


def _packing(res):
    return res.packing if hasattr(res, "packing") else res[0]


@pytest.mark.parametrize("mode", ["fixed", "auto"])
def test_md_and_fire_equal_for_every_thread_count(bl, policy, mode):
    policy(mode)
    hot = bl.replace(velocities=np.random.default_rng(1).normal(0, 1e-2, (bl.n, 2)))
    md = [_packing(gs.run_nve(hot, 300, threads=t)) for t in (1, 2, 3, 2)]
    # the hot run rebuilds its list: the team path goes through builds too
    assert md[0].metadata["neighbour_builds"] > 1
    fire = [_packing(gs.Compressor(4e-5, relaxer=gs.FIRE(threads=t), tol=1e-8)
                     .compress(bl)) for t in (1, 2, 3)]
    for k in range(1, 4):
        assert _same(md[0], md[k])
    assert _same(fire[0], fire[1]) and _same(fire[0], fire[2])
    assert not _same(md[0], hot)          # something did happen


@pytest.mark.parametrize("mode", ["fixed", "auto"])
def test_frictional_damped_md_and_forces_equal(pn, policy, mode):
    policy(mode)
    runs = [_packing(gs.Compressor(4e-4, relaxer=gs.DampedMD(threads=t)).compress(pn))
            for t in (1, 2)]
    assert _same(runs[0], runs[1])
    assert np.any(runs[0].omegas != 0)
    h0, h1 = runs[0].history, runs[1].history
    assert np.array_equal(h0[0], h1[0]) and np.array_equal(h0[1], h1[1])
    f1, t1 = gs.evaluate_forces(runs[0], threads=1)
    f2, t2 = gs.evaluate_forces(runs[0], threads=2)
    assert np.array_equal(f1, f2) and np.array_equal(t1, t2)


@pytest.mark.parametrize("sample_every", [1, 7, 400])
def test_plain_frictional_md_equal_for_every_thread_count(pn, policy, sample_every):
    # plain frictional MD: the team reads a step's tests after the next step's first
    # barrier, except at a block's end; blocks of 1, 7 and all 400 steps, hot enough to
    # rebuild the list, slide springs and spin disks
    policy("fixed")
    rng = np.random.default_rng(4)
    hot = pn.replace(velocities=rng.normal(0, 3e-2, (pn.n, 2)),
                     omegas=rng.normal(0, 3e-2, pn.n))
    runs = [gs.run_nve(hot, 400, threads=t, sample_every=sample_every) for t in (1, 2, 3)]
    assert runs[0].packing.metadata["neighbour_builds"] > 1
    for r in runs[1:]:
        assert _same(runs[0].packing, r.packing)
        assert np.array_equal(runs[0].energies, r.energies)
        h0, h1 = runs[0].packing.history, r.packing.history
        assert np.array_equal(h0[0], h1[0]) and np.array_equal(h0[1], h1[1])
    assert not _same(runs[0].packing, hot)


@pytest.mark.parametrize("method", ["rescale", "fire"])
def test_preparation_routes_equal(policy, method):
    # "auto": thousands of short blocks, which a forced team runs slowly on a busy box
    policy("auto")
    sc = gs.Scene.preset("BL", n=200, seed=2)
    a = gs.prepare(sc, x_target=2e-3, threads=1, method=method)
    b = gs.prepare(sc, x_target=2e-3, threads=2, method=method)
    assert _same(a, b), method


def _engine(n, threads, seed=0, v=0.05, mu=0.0):
    rng = np.random.default_rng(seed)
    r = np.where(rng.random(n) < 0.5, 0.5, 0.7) / 1.2
    box = float(np.sqrt(np.pi * np.sum(r ** 2) / 0.84))
    pos = rng.uniform(0, box, (n, 2))
    vel = rng.normal(0, v, (n, 2))
    om = rng.normal(0, v, n) if mu else None
    return Engine(pos, vel, r, np.ones(n), box, 1.0, 0.2, 0.5, 0.05, mu, mu > 0, 0.2,
                  threads, omegas=om)


def test_list_overflow_inside_a_team_block(policy):
    """A list that outgrows its capacity in the middle of a team block is rebuilt and
    the interrupted step finished, as with one thread."""
    policy("fixed")
    engines = [_engine(600, t, v=0.3) for t in (1, 2)]
    for e in engines:
        e.reserve(e.n_pairs)           # no spare slot: the first growth overflows
        cap0 = e.capacity
        e.compute_forces(1)
        st, done = e.md(300, 0.02, 0.0, 1)
        assert (st, done) == (0, 300)
        assert e.capacity > cap0       # it did overflow and grow
    assert engines[0].n_builds > 1
    assert np.array_equal(engines[0].positions, engines[1].positions)
    assert np.array_equal(engines[0].velocities, engines[1].velocities)
    assert engines[0].n_builds == engines[1].n_builds


@pytest.mark.parametrize("mode, gam", [(0, 0.0), (1, 0.0), (1, 0.3)])
def test_fused_md_block_equals_step_by_step(policy, mode, gam):
    """Plain MD runs a step's second half kick and the next step's kick and drift as
    one pass (one thread and the team); the same steps taken one call at a time (each
    call ends with its own kick, nothing fused) give the same bits, through list builds
    and a list overflow inside the block."""
    policy("fixed")
    ref = _engine(600, 1, v=0.3)
    ref.compute_forces(mode)
    for _ in range(200):
        assert ref.md(1, 0.02, gam, mode) == (0, 1)
    assert ref.n_builds > 2
    for t in (1, 2, 3):
        e = _engine(600, t, v=0.3)
        e.reserve(e.n_pairs)           # no spare slot: the first growth overflows
        e.compute_forces(mode)
        assert e.md(200, 0.02, gam, mode) == (0, 200), t
        for name in ("positions", "velocities", "force"):
            assert np.array_equal(getattr(e, name), getattr(ref, name)), (t, name)
        assert e.n_builds == ref.n_builds


def _random_bl(n, seed):
    """A BL packing of n disks at uniformly random positions, phi = 0.86 (overlapping:
    FIRE from there resets often and rebuilds its list)."""
    sc = gs.Scene.preset("BL", n=n, seed=seed)
    rng = np.random.default_rng(seed)
    r = sc.sample_radii(rng)
    box = float(np.sqrt(np.pi * np.sum(r ** 2) / 0.86))
    return gs.Packing(rng.uniform(0, box, (sc.n, 2)), r, box, scene=sc)


@pytest.fixture(params=["chain", "split"])
def lane_split(request):
    """FIRE's team lane sums as thread 0's chains continued by every thread over the
    others' terms (every team of two), or split between the threads (the path from
    _fire_split_min particles and 3 threads, forced here at every N and 2 threads)."""
    from granstoch._core._engine import _fire_split_min
    old = (_fire_split_min(10 ** 9, 3) if request.param == "chain"
           else _fire_split_min(0, 2))
    yield request.param
    _fire_split_min(*old)


def test_fire_from_random_in_a_team_with_a_ragged_lane_tail(policy, lane_split):
    """FIRE from overlapping random positions (many P <= 0 resets and list builds), N
    not a multiple of the 8 summation lanes and not of the thread count: the team's
    per-range terms and lane sums give the one-thread bits, whether every thread forms
    the eight lane sums or each its share of them (3 threads: 2, 3 and 3 lanes)."""
    policy("fixed")
    p = _random_bl(403, 4)
    out = [gs.FIRE(threads=t).relax(p, tol=1e-9, require_jammed=False) for t in (1, 2)]
    assert out[0].params["n_resets"] > 5 and out[0].params["neighbour_builds"] > 5
    assert _same(out[0].packing, out[1].packing)
    assert out[1].steps == out[0].steps and out[1].params == out[0].params
    # 3 threads on this 2-core machine spin against each other: a shorter run
    part = [gs.FIRE(threads=t).relax(p, tol=1e-9, max_steps=150, raise_on_failure=False,
                                     require_jammed=False) for t in (1, 3)]
    assert part[0].params["n_resets"] > 0 and part[0].steps == 150
    assert _same(part[0].packing, part[1].packing)


@pytest.mark.parametrize("mode", [0, 1])
def test_rescaling_kernel_in_a_team(policy, mode):
    """The radius-rescaling protocol (overlap sum in list order on thread 0, radii
    rescaled by every thread, pair radii by each thread's rows) gives the one-thread
    bits, with pure springs and with the damped law, for 2 and 3 threads."""
    policy("fixed")
    out = []
    for t in (1, 2, 3):
        e = _engine(500, t, seed=2)
        e.compute_forces(mode)
        st, done = e.rescale_md(100, 0.02, 0.0, mode, 1e-9, 5e-3, 2.0, 1e-9)
        assert done == 100
        out.append((np.array(e.positions), np.array(e.radii), e.mean_diameter))
    for k in (1, 2):
        assert np.array_equal(out[0][0], out[k][0]) and np.array_equal(out[0][1], out[k][1])
        assert out[0][2] == out[k][2]
    assert not np.array_equal(out[0][1], _engine(500, 1, seed=2).radii)   # rescaled


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_team_by_particle_range_equal_for_many_ranges(policy, mode):
    """Pure springs (0), the damped law (1) and the frictional law (2), 1 to 5 threads
    on 2000 particles: the raw engine keeps the random index order of its input, so
    almost every pair crosses from one thread's rows to another's particles (the
    spatially ordered case, few crossing pairs and the periodic wrap, is the packing
    tests above); forces alone (the team under "fixed") and hot MD through list builds
    give the one-thread bits (springs and spins included)."""
    policy("fixed")
    mu = 0.5 if mode == 2 else 0.0
    forces, states = [], []
    for t in (1, 2, 4, 5):
        e = _engine(2000, t, seed=6, v=0.2, mu=mu)
        e.compute_forces(mode)
        forces.append((np.array(e.force), np.array(e.torque)))
        b0 = e.n_builds
        e.md(300, 0.02, 0.0, mode)
        assert e.n_builds > b0 + 1
        st = [np.array(e.positions), np.array(e.velocities), np.array(e.force)]
        if mode == 2:
            st += [np.array(e.omegas), np.array(e.torque), *e.history()]
        states.append(st)
    assert np.any(forces[0][0] != 0)
    if mode == 2:
        assert np.any(forces[0][1] != 0) and len(states[0][-1]) > 0
    for k in range(1, 4):
        assert all(np.array_equal(a, b) for a, b in zip(forces[0], forces[k])), k
        assert all(np.array_equal(a, b) for a, b in zip(states[0], states[k])), k


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork")
def test_forked_child_of_a_threaded_process_runs_one_thread(policy):
    """GNU OpenMP's thread pool does not survive fork(): a child entering a parallel
    region after its parent used one hangs.  The engine runs such a child on one thread
    (warning once for engines built there; an engine the parent built runs its blocks
    on one thread too): both finish, with the bits of the parent's runs."""
    policy("fixed")
    e = _engine(1500, 2, seed=8)
    e.compute_forces(0)
    e.md(50, 0.02, 0.0, 0)            # the parent has now run a team
    ref = np.array(e.positions)
    s = _engine(1500, 1, seed=8)
    s.compute_forces(0)
    s.md(70, 0.02, 0.0, 0)
    ref70 = np.array(s.positions)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                      # child: never return into pytest
        code = 1
        try:
            import warnings
            with warnings.catch_warnings(record=True) as rec:
                warnings.simplefilter("always")
                c = _engine(1500, 2, seed=8)
                c.compute_forces(0)
                c.md(50, 0.02, 0.0, 0)
            # and the parent's own 2-thread engine, used here, runs on one thread
            e.md(20, 0.02, 0.0, 0)
            ok = (c.nthreads == 1 and np.array_equal(np.array(c.positions), ref)
                  and any("forked" in str(x.message) for x in rec)
                  and np.array_equal(np.array(e.positions), ref70))
            code = 0 if ok else 3
        finally:
            os.write(w, bytes([code]))
            os._exit(0)
    os.close(w)
    import select
    ready, _, _ = select.select([r], [], [], 60)
    if not ready:
        os.kill(pid, 9)
    os.waitpid(pid, 0)
    assert ready, "the forked child hung"
    assert os.read(r, 1) == bytes([0])


def test_auto_policy_records_rates(policy):
    policy("auto")
    e = _engine(3000, 2, seed=4)
    e.compute_forces(0)
    e.md(400, 0.02, 0.0, 0)
    one, team = e.thread_rates["md"]
    assert team > 0 and one > 0        # both measured: the faster one is used
    assert _engine(300, 1).thread_rates["md"] == (0.0, 0.0)


def test_auto_policy_accounts_for_every_step_and_build(policy):
    """Every step of the timed driver is counted once (one thread or team), and the
    list builds it needed are timed apart from the chunks."""
    policy("auto")
    e = _engine(3000, 2, seed=4, v=0.3)       # fast particles: several list builds
    e.compute_forces(0)
    b0, s0 = e.n_builds, e.thread_usage["build_s"]
    e.md(700, 0.02, 0.0, 0)
    u = e.thread_usage
    assert sum(u["md"]) == 700 and u["fire"] == (0, 0)
    assert e.n_builds - b0 >= 3
    assert u["build_s"] > s0               # the builds inside the run were timed
    policy("fixed")                           # the fixed team has no timed driver
    f = _engine(3000, 2, seed=4, v=0.3)
    f.compute_forces(0)
    f.md(50, 0.02, 0.0, 0)
    assert f.thread_usage["md"] == (0, 0)


def test_thread_arguments():
    with pytest.raises(ValueError, match="policy"):
        set_thread_policy("fast")
    assert auto_threads(AUTO_MIN_PARTICLES - 1) == 1
    cores = min(64, usable_cores())
    for n in (AUTO_MIN_PARTICLES, 3 * PARTICLES_PER_THREAD, 1 << 20):
        assert auto_threads(n) == max(1, min(cores, n // PARTICLES_PER_THREAD)), n
    assert resolve_threads(None, 10) == 1
    assert resolve_threads(3, 10) == 3
    with pytest.raises(ValueError, match="threads"):
        resolve_threads(0, 10)
    with pytest.raises(TypeError, match="threads"):
        gs.FIRE(threads=1.5)


def test_default_threads_is_auto(bl):
    a = _packing(gs.run_nve(bl.replace(velocities=np.full((bl.n, 2), 1e-3)), 50))
    b = _packing(gs.run_nve(bl.replace(velocities=np.full((bl.n, 2), 1e-3)), 50,
                            threads=2))
    assert _same(a, b)
    assert gs.FIRE().threads is None


@pytest.fixture
def shuffled():
    """The teams move their particle ranges to skewed places at every window."""
    from granstoch._core._engine import _shuffle_ranges
    old = _shuffle_ranges(True)
    yield
    _shuffle_ranges(old)


def test_moving_ranges_give_the_one_thread_bits(bl, pn, policy, shuffled):
    """The MD and FIRE teams move their particle ranges to where the threads finish
    together (gs_rebalance); forced to move them every window to arbitrary places (odd
    boundaries too), pure-spring MD through list builds, plain frictional MD with
    sliding springs, damped MD with friction (DampedMD) and without (the raw engine's
    random order, most pairs crossing ranges), the radius-rescaling protocol and FIRE
    give the one-thread bits for 2 and 3 threads, and the ranges did move."""
    policy("fixed")
    hot = bl.replace(velocities=np.random.default_rng(1).normal(0, 1e-2, (bl.n, 2)))
    md = [gs.run_nve(hot, 300, threads=t).packing for t in (1, 2, 3)]
    assert md[0].metadata["neighbour_builds"] > 1
    assert _same(md[0], md[1]) and _same(md[0], md[2])
    rng = np.random.default_rng(4)
    fr_hot = pn.replace(velocities=rng.normal(0, 3e-2, (pn.n, 2)),
                        omegas=rng.normal(0, 3e-2, pn.n))
    fr = [gs.run_nve(fr_hot, 300, threads=t) for t in (1, 2, 3)]
    for r in fr[1:]:
        assert _same(fr[0].packing, r.packing)
        h0, h1 = fr[0].packing.history, r.packing.history
        assert np.array_equal(h0[0], h1[0]) and np.array_equal(h0[1], h1[1])
    fire = [gs.Compressor(4e-4, relaxer=gs.FIRE(threads=t), tol=1e-8).compress(bl)
            for t in (1, 2, 3)]
    assert fire[0].steps > 100
    assert _same(fire[0].packing, fire[1].packing) and _same(fire[0].packing,
                                                               fire[2].packing)
    damped = [gs.Compressor(4e-4, relaxer=gs.DampedMD(threads=t)).compress(pn)
              for t in (1, 2)]
    assert _same(damped[0].packing, damped[1].packing)
    for mode in (0, 1):
        # the raw engine's random order: most pairs cross between the ranges
        raw = []
        for t in (1, 2, 3):
            e = _engine(2000, t, seed=6, v=0.2)
            e.compute_forces(mode)
            e.md(300, 0.02, 0.1 * mode, mode)
            raw.append((np.array(e.positions), np.array(e.velocities)))
        for k in (1, 2):
            assert all(np.array_equal(a, b) for a, b in zip(raw[0], raw[k])), (mode, k)
    resc = []
    for t in (1, 2, 3):
        e = _engine(500, t, seed=2)
        e.compute_forces(0)
        assert e.rescale_md(100, 0.02, 0.0, 0, 1e-9, 5e-3, 2.0, 1e-9)[1] == 100
        resc.append((np.array(e.positions), np.array(e.radii)))
        if t > 1:
            ranges = e.thread_usage["ranges"]
            assert len(ranges) == t + 1 and ranges[-1] == 500
            assert ranges != tuple(500 * u // t for u in range(t + 1))   # they moved
    for k in (1, 2):
        assert all(np.array_equal(a, b) for a, b in zip(resc[0], resc[k]))


def test_equal_range_policy_keeps_the_equal_split(policy, shuffled):
    """set_range_policy("equal") keeps N / threads particles per thread (the forced
    moves of the test hook included) with the same bits; a bad policy is refused with
    its value named."""
    from granstoch._core._engine import set_range_policy
    policy("fixed")
    old = set_range_policy("equal")
    try:
        e = _engine(400, 2, v=0.1)
        e.compute_forces(0)
        e.md(200, 0.01, 0.0, 0)
        assert e.thread_usage["ranges"] == (0, 200, 400)
        eq = np.array(e.positions)
    finally:
        set_range_policy(old)
    e = _engine(400, 2, v=0.1)
    e.compute_forces(0)
    e.md(200, 0.01, 0.0, 0)
    assert e.thread_usage["ranges"] != (0, 200, 400)
    assert np.array_equal(eq, np.array(e.positions))
    with pytest.raises(ValueError, match="'sideways'"):
        set_range_policy("sideways")


def test_a_bailed_team_chunk_counts_as_at_most_twice_one_thread():
    """The thread choice's estimator (gs_record), by hand: a team chunk cut short by a
    slow step records at most 2x the one-thread estimate (or 2x the 15 ns guess before
    any), so one such probe cannot lock the team out for long; a first chunk that ran
    to its end counts in full, a later one by the damped rule (0.6 old + 0.4 new, the
    new at most 1.5x the old, a bailed one at most 2x)."""
    from granstoch._core._engine import _record_chunk
    n = 8192

    def chunk(ns, steps=10):     # seconds of a chunk at ns per particle-step
        return steps * n * ns * 1e-9

    # a probe of the team (one thread the faster: 13 against 20 ns) cut short at 100 ns
    e1, eT, since = _record_chunk(13e-9, 20e-9, 5, 1, chunk(100), 10, n, 1)
    assert e1 == 13e-9 and eT == pytest.approx(26e-9, rel=1e-12) and since == 0
    # the same probe run to its end, slower than the team's estimate: the damped rule,
    # 0.6 * 20 + 0.4 * min(100, 1.5 * 20)
    assert _record_chunk(13e-9, 20e-9, 5, 1, chunk(100), 10, n, 0)[1] == \
        pytest.approx(0.6 * 20e-9 + 0.4 * 30e-9, rel=1e-12)
    # the very first chunk (nothing measured yet), cut short: 2 x 15 ns
    assert _record_chunk(0.0, 0.0, 0, 1, chunk(200), 10, n, 1)[1] == \
        pytest.approx(30e-9, rel=1e-12)
    assert _record_chunk(0.0, 0.0, 0, 1, chunk(200), 10, n, 0)[1] == \
        pytest.approx(200e-9, rel=1e-12)
    # the team in use (8 against 13 ns), a chunk cut short at 80 ns: capped at 26 by the
    # one-thread figure, then at 2 x 8 by the damped rule: 0.6 * 8 + 0.4 * 16
    assert _record_chunk(13e-9, 8e-9, 0, 1, chunk(80), 10, n, 1)[1] == \
        pytest.approx(11.2e-9, rel=1e-12)


def test_a_team_found_slower_by_a_young_estimate_is_timed_again_soon():
    """The thread choice (gs_pick), by hand: the slower choice is timed again after
    every = clamp(0.25 (r - 1) / 0.03, 8, 256) chunks of the faster (r the ratio of the
    estimates), but a team found slower in fewer than 3 timed chunks after 2 (a cold
    first team chunk must not lock the team out for 8); one thread's estimate keeps the
    normal schedule."""
    from granstoch._core._engine import _pick_chunk
    # nothing timed yet: the team first, then one thread
    assert _pick_chunk(0.0, 0.0, 0, 0) == 1
    assert _pick_chunk(0.0, 9e-9, 0, 1) == 0
    # the team slower (16 against 13 ns: every = 8), its estimate from one chunk
    assert [_pick_chunk(13e-9, 16e-9, k, 1) for k in range(4)] == [0, 0, 1, 1]
    # ... and from three: one thread until 8 chunks have run
    assert [_pick_chunk(13e-9, 16e-9, k, 3) for k in (2, 7, 8)] == [0, 0, 1]
    # the team faster (8 against 20 ns: every = 12), from one chunk or five: one
    # thread is timed again after 12 team chunks either way
    for young in (1, 5):
        assert [_pick_chunk(20e-9, 8e-9, k, young) for k in (2, 11, 12)] == [1, 1, 0]


@pytest.mark.parametrize("threads", [1, 2])
def test_fire_kick_formed_ahead_gives_the_kick_pass_bits(policy, lane_split, threads):
    """FIRE's force pass forms the next iteration's kick ahead (its step size predicted
    for F.v > 0: unchanged during the first n_delay iterations, then f_inc times, capped
    at dt_max) and the iteration takes it instead of running its own kick pass.  From
    random positions (resets, where the prediction is dropped, and list builds), one
    thread and a team, against the kick pass in every iteration: the same bits, and the
    kick formed ahead taken wherever it can be."""
    from granstoch._core._engine import _fire_ahead, _fire_ahead_count
    policy("fixed")
    p = _random_bl(403, 7)
    out = {}
    old = _fire_ahead()
    try:
        for on in (False, True):
            _fire_ahead(on)
            _fire_ahead_count()
            out[on] = gs.FIRE(threads=threads).relax(p, tol=1e-9, max_steps=3000,
                                                     raise_on_failure=False,
                                                     require_jammed=False)
            out[on, "n"] = _fire_ahead_count()
    finally:
        _fire_ahead(old)
    off, on = out[False], out[True]
    assert off.params["n_resets"] > 5 and off.params["neighbour_builds"] > 5
    assert off.params["dt_largest"] == off.params["dt"] * off.params["dt_max_factor"]
    assert out[False, "n"] == 0
    # one block: every iteration takes it but the resets (the first one included, at
    # v = 0), which run their own kick
    assert out[True, "n"] == on.steps - off.params["n_resets"]
    assert _same(off.packing, on.packing)
    assert on.steps == off.steps and on.params == off.params


def test_fire_ahead_rejects_a_non_boolean():
    from granstoch._core._engine import _fire_ahead
    old = _fire_ahead()
    with pytest.raises(TypeError, match="'yes'"):
        _fire_ahead("yes")
    assert _fire_ahead() == old


def test_fire_split_min_rejects_a_negative_count_and_a_team_of_one():
    from granstoch._core._engine import _fire_split_min
    old = _fire_split_min()
    with pytest.raises(ValueError, match="-1"):
        _fire_split_min(-1)
    with pytest.raises(ValueError, match="threads.*1"):
        _fire_split_min(None, 1)
    assert _fire_split_min() == old


def _overlap_sum(pos, r, box):
    """Sum over touching pairs of R_i + R_j - |x_j - x_i| (minimum image)."""
    from scipy.spatial import cKDTree
    pos = np.mod(pos, box)
    pairs = cKDTree(pos, boxsize=box).query_pairs(2 * float(np.max(r)), output_type="ndarray")
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    d -= box * np.round(d / box)
    ov = r[pairs[:, 0]] + r[pairs[:, 1]] - np.hypot(d[:, 0], d[:, 1])
    return float(np.sum(ov[ov > 0]))


@pytest.mark.parametrize("when", ["last", "every", "end"])
def test_team_blocks_leave_the_one_thread_overlap_sums(policy, bl, when):
    """The team's plain MD and FIRE blocks write the per-pair overlaps only in the last
    force pass they plan ("last"; "every": in every pass); a block that ends earlier (a
    FIRE block that converges; "end": every block) takes them at its end from the
    positions of its last pass: the overlap sums (read by the energies and the
    protocols) equal the one-thread ones bit for bit after every block, for 2 and 3
    threads."""
    from granstoch._core._engine import _overlap_writes
    from granstoch.engine.core import Engine, FireState, Mode, Status, time_step
    old = _overlap_writes(when)
    try:
        policy("fixed")
        hot = bl.replace(velocities=np.random.default_rng(2).normal(0, 1e-2, (bl.n, 2)))
        dt = time_step(hot.scene)
        squeezed = gs.Compressor(4e-3).scaled(bl)
        dtf = time_step(squeezed.scene, None, squeezed.masses, damped=False)
        params = gs.FIRE().fire_params(dtf)
        out = []
        for t in (1, 2, 3):
            e = Engine(hot, t)
            e.compute_forces(Mode.CONSERVATIVE)
            md = []
            for steps in (37, 1, 50):
                assert e.run_md(steps, dt, Mode.CONSERVATIVE)[1] == steps
                md.append((e.overlap_sum, e._core.overlap2_sum, e.energies()))
            f = Engine(squeezed, t, velocities=np.zeros((bl.n, 2)))
            f.compute_forces(Mode.CONSERVATIVE)
            state, fire = FireState.start(dtf, params), []
            while True:
                st, state = f.run_fire(state.iteration + 40, 1e-9, params, state)
                fire.append((state.iteration, f.overlap_sum, f._core.overlap2_sum))
                if st != Status.OK:
                    break
            out.append((md, fire, st))
        # the last FIRE block ended before its planned end, and the sums are not zero
        assert out[0][2] == Status.CONVERGED and out[0][1][-1][0] % 40 != 0
        assert out[0][1][-1][1] > 0.0 and out[0][0][-1][0] > 0.0
        # and they are the overlaps of the final positions (brute force, scipy)
        for eng, box in ((e, hot.box), (f, squeezed.box)):
            assert eng.overlap_sum == pytest.approx(_overlap_sum(eng.positions, eng.radii,
                                                                 box), rel=1e-10)
        for k in (1, 2):
            assert out[k] == out[0], k
    finally:
        _overlap_writes(old)


def test_overlap_writes_rejects_an_unknown_setting():
    from granstoch._core._engine import _overlap_writes
    old = _overlap_writes()
    with pytest.raises(ValueError, match="'sometimes'"):
        _overlap_writes("sometimes")
    assert _overlap_writes() == old


def test_fire_in_short_chunks_of_the_thread_choice(policy):
    """The thread-count choice in chunks of two iterations (one thread and the team
    alternating, each chunk taking F.v and |F|^2 from the one before instead of forming
    them again): FIRE from random gives the one-thread bits."""
    from granstoch._core._engine import _chunk_seconds
    policy("auto")
    p = _random_bl(403, 6)
    ref = gs.FIRE(threads=1).relax(p, tol=1e-9, max_steps=600, raise_on_failure=False,
                                   require_jammed=False)
    old = _chunk_seconds(1e-6)
    try:
        out = gs.FIRE(threads=2).relax(p, tol=1e-9, max_steps=600, raise_on_failure=False,
                                       require_jammed=False)
    finally:
        _chunk_seconds(old)
    assert ref.steps == 600 and ref.params["n_resets"] > 0
    assert _same(ref.packing, out.packing) and out.params == ref.params


def test_chunk_seconds_rejects_a_non_positive_length():
    from granstoch._core._engine import _chunk_seconds
    old = _chunk_seconds()
    with pytest.raises(ValueError, match="-1"):
        _chunk_seconds(-1.0)
    assert _chunk_seconds() == old


@pytest.fixture(params=[1.0, 0.3, 0.0])
def build_scratch(request):
    """The share of its scratch slice each thread t > 0 of a team build gets: all of
    it, or so little that some (0.3) or all (0.0) of its rows are scanned again in
    place (gs_list_build)."""
    from granstoch._core._engine import _build_scratch
    old = _build_scratch(request.param)
    yield request.param
    _build_scratch(old)


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_team_list_build_gives_the_serial_list(policy, build_scratch, mu):
    """The neighbour list built by a team (each thread the rows of its particles, copied
    after those of the threads before it, or scanned again in place where they overflow
    the thread's scratch) is the one-thread list slot for slot: at set-up (N above the
    standalone team build's 16384) and at the builds inside hot MD blocks, 2 and 3
    threads, in the random index order of the raw engine (rows of every length in
    every thread); with springs (mu > 0) carried the same way."""
    from granstoch._core._engine import _team_build_count
    policy("fixed")
    mode = 2 if mu else 0
    _team_build_count()
    ref = _engine(17000, 1, seed=7, v=0.2, mu=mu)
    assert _team_build_count() == 0
    ref_list0 = ref.list_arrays()
    ref.compute_forces(mode)
    b0 = ref.n_builds
    ref.md(120, 0.02, 0.0, mode)
    assert ref.n_builds > b0 + 1          # hot enough to rebuild inside the block
    for t in (2, 3):
        e = _engine(17000, t, seed=7, v=0.2, mu=mu)
        assert _team_build_count() == 1   # the set-up build ran on the team
        lists = e.list_arrays()
        for key, a in ref_list0.items():
            assert np.array_equal(lists[key], a), (t, key)
        e.compute_forces(mode)
        e.md(120, 0.02, 0.0, mode)
        assert e.n_builds == ref.n_builds
        assert _team_build_count() == e.n_builds - b0
        for key, a in ref.list_arrays().items():
            assert np.array_equal(e.list_arrays()[key], a), (t, key)
        assert np.array_equal(e.positions, ref.positions)
        if mu:
            h0, h1 = ref.history(), e.history()
            assert len(h0[0]) > 0
            assert np.array_equal(h0[0], h1[0]) and np.array_equal(h0[1], h1[1])


def test_build_scratch_rejects_a_fraction_outside_0_1():
    from granstoch._core._engine import _build_scratch
    with pytest.raises(ValueError, match="1.5"):
        _build_scratch(1.5)
    assert _build_scratch() == 1.0
