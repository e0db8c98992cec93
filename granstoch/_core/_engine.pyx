# cython: language_level=3
"""Compiled contact-dynamics core of granstoch (2D soft disks, periodic square box).

Layout
------
All state lives in numpy buffers allocated by Python (in :class:`Engine`); the kernels
are ``nogil`` C functions over a struct of raw pointers into those buffers (``Sys``).
They run whole blocks of time steps and return an int status:

====  =====================================================================
code  meaning
====  =====================================================================
0     ST_OK: the block of steps finished
1     ST_CONVERGED: the convergence criterion of the block was met
2     ST_OVERFLOW: the neighbour list needs more than ``cap`` slots
      (``Sys.need`` holds the count); Python reallocates and re-enters with
      ``resume=1``, which repeats the rebuild and finishes the interrupted step
3     ST_FIRE_STUCK: FIRE saw P <= 0 for more than N_neg_max steps in a row
4     ST_NONFINITE: a force or position became NaN/inf
====  =====================================================================

Neighbour list
--------------
Half Verlet list in CSR form (row i holds partners j > i), built from a cell list of
cells no smaller than ``2 R_max + skin`` (all 9 images tested by brute force when fewer
than 3 cells fit), with a per-pair cut-off ``R_i + R_j + skin``.  Every pair stores the
periodic image of its partner as two int8 (partner at ``r_j + sh L``); positions are
wrapped into [0, L) only at rebuilds, so the force loop needs no minimum-image
rounding.  Rebuild when ``max_i |r_i - r_i(build)| + max(0, R_max - R_max(build)) >
skin / 2``: a pair outside the list had ``d > R_i + R_j + skin`` at the build, so it
cannot overlap before the displacement plus radius growth of each partner reaches
skin / 2.  Frictional history is carried across rebuilds by matching (i, j, image)
(the image corrected for the wrap of both particles at this rebuild).

Force laws (overlap x = R_i + R_j - d, normal n from i to j, t = (-n_y, n_x))
----------------------------------------------------------------------------------
normal:      f_n = k_n x - eta_n (v_j - v_i).n (repulsive > 0; the dashpot resists the
             normal relative velocity, i.e. +eta_n dx/dt; no clipping)
tangential:  y += dt * v_t, first projected onto the current tangent line
             (y <- y - (y.n) n); v_t = tangential part of the contact-point velocity
             (v_j - v_i) - (omega_i R_i + omega_j R_j) t;
             trial f_t = -k_t y - eta_t v_t (force on j);
             Coulomb: if |f_t| > mu |f_n|: f_t <- f_t mu|f_n|/|f_t| and the spring is
             reset to y = -(f_t + eta_t v_t) / k_t (the LAMMPS gran/hooke/history rule,
             so that spring and dashpot together give exactly the Coulomb force);
             y = 0 as soon as the pair does not overlap (history removed).
torques:     tau_i = -R_i f_s, tau_j = -R_j f_s with f_s = f_t . t.
The frictionless path is a separate function with no history, spin or torque work.

Performance layout (measured on the benchmark packing, N = 8192, 21930 listed pairs;
see benchmarks/README.md)
----------------------------------------------------------------------------------------
* Pair loops are flat over the listed pairs (row index per pair in ``prow``), SIMD,
  branch-free, and write one pair force per pair; a scalar scatter then adds it to both
  partners in list order (one 128-bit add per side; frictional: force and f_t . t in one
  (N, 4) accumulator row, T_i = -R_i * sum f_t . t).  The loops are bound by the
  gathers of partner data, so nothing per pair is gathered that can be kept per pair
  (``prs`` = R_i + R_j, refreshed at builds and radius rescaling) or per particle
  (``omr`` = omega R).
* Sums over particles (FIRE's F.v, |F|^2, |v|^2) use 8 fixed lanes: vectorised, and the
  same bits on every ISA clone; maxima are exact in any order.  Every result is
  deterministic for a given thread count.
"""

cimport cython
from libc.math cimport sqrt, floor, fabs, rint
from libc.string cimport memcpy, memset

import os

import numpy as np
cimport numpy as cnp

from ..validation import check_int, check_positive, check_threads

cnp.import_array()

cdef extern from "gs_heap.h":
    int gs_keep_heap(long nbytes) noexcept nogil
    int gs_heap_threshold(int which) noexcept nogil

#: MiB of freed heap the process keeps (glibc's M_TOP_PAD), set at import: engines are
#: built and freed once per relaxation, and fresh pages cost page faults (gs_heap.h).
#: With it, blocks up to 32 MiB come from the heap, which keeps up to 512 MiB of freed
#: memory (M_MMAP_THRESHOLD, M_TRIM_THRESHOLD).  ``GRANSTOCH_HEAP_PAD_MIB`` changes the pad
#: (0: glibc's defaults, all three left alone); a ``MALLOC_TOP_PAD_``,
#: ``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_`` of the user's own is left alone.
HEAP_PAD_MIB = 16


def keep_heap(mib):
    """Keep ``mib`` MiB of freed heap in the process (glibc's M_TOP_PAD; 0: none kept).

    Returns True if the C library took it (False where it is not glibc)."""
    mib = int(mib)
    if mib < 0 or mib > 1024:
        raise ValueError(f"mib must be in [0, 1024], got {mib}")
    return gs_keep_heap(mib << 20) == 1


def _keep_heap_at_import():
    if "MALLOC_TOP_PAD_" in os.environ:
        return
    raw = os.environ.get("GRANSTOCH_HEAP_PAD_MIB", "").strip()
    try:
        mib = HEAP_PAD_MIB if not raw else int(raw)
    except ValueError:
        raise ValueError(f"GRANSTOCH_HEAP_PAD_MIB must be an integer number of MiB, "
                         f"got {raw!r}") from None
    if mib:
        keep_heap(mib)
        # the pad alone freezes glibc's mmap and trim thresholds at 128 KiB: an
        # engine's larger buffers would be mapped afresh each time (gs_heap.h)
        if "MALLOC_MMAP_THRESHOLD_" not in os.environ:
            gs_heap_threshold(0)
        if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
            gs_heap_threshold(1)


_keep_heap_at_import()

# Pair and particle kernels in plain C: granstoch/_core/engine_kernels.h (read it as C).
cdef extern from "engine_kernels.h":
    int gs_use_avx2
    int gs_use_x8
    int gs_x8_ok() noexcept nogil
    int gs_avx2_default() noexcept nogil
    int gs_avx2_usable() noexcept nogil
    long gs_listed_contacts(long m, const double* pos, const double* prs,
                            const int* row, const int* nbr, const signed char* sh,
                            double L, double min_ov, int* ci,
                            int* cj) noexcept nogil
    void gs_pair_radii(long m, const int* row, const int* nbr, const double* rad,
                       double* prs) noexcept nogil
    double gs_forces_nf(long k0, long k1, const double* pos, const double* vel,
                        const double* prs, const int* row, const int* nbr,
                        const signed char* sh, double L, double kn, double etan,
                        int damped, double* pov, double* fb) noexcept nogil
    double gs_forces_fr(long k0, long k1, const double* pos, const double* vel,
                        const double* omr, const double* prs, const int* row,
                        const int* nbr, const signed char* sh, double L, double kn,
                        double etan, double kt, double etat, double mu, double dt,
                        double* hist, double* pov, double* pyt, double* f4) noexcept nogil
    void gs_unpack_fr(long n, const double* f4, const double* rad, double* frc,
                      double* trq) noexcept nogil
    double gs_kick_drift(long n, double h, double dt, double gam, double* vel,
                         const double* frc, const double* invm, double* pos,
                         const double* ref) noexcept nogil
    void gs_kick2(long n, double h, double c2, double* vel, const double* frc,
                  const double* invm, double* out) noexcept nogil
    double gs_kick_drift_fr(long n, double h, double dt, double gam, double* vel,
                            const double* frc, const double* invm, double* pos,
                            const double* ref, double* omg, const double* trq,
                            const double* invI, const double* rad,
                            double* omr) noexcept nogil
    void gs_unpack_kick2_fr(long n, double h, double c2, double* f4,
                            const double* rad, double* frc, double* trq, double* vel,
                            const double* invm, double* omg, const double* invI,
                            double* out) noexcept nogil
    double gs_kick2_drift(long n, double h, double c2, double dt, double gam,
                          double* vel, double* frc, const double* invm, double* pos,
                          const double* ref, double* out) noexcept nogil
    void gs_times(long n, const double* a, const double* b, double* out) noexcept nogil
    void gs_spin_kick(long n, double h, double gam, double* omg, const double* trq,
                      const double* invI) noexcept nogil
    void gs_spin_kick2(long n, double h, double c2, double* omg, const double* trq,
                       const double* invI, const double* rad, double* out) noexcept nogil
    double gs_fire_terms(long n, const double* frc, const double* vel,
                         const double* invm, double* out) noexcept nogil
    int gs_max_norms(long n, const double* frc, const double* vel, const double* invm,
                     int fr, const double* rad, const double* trq, const double* invI,
                     const double* omg, double* out) noexcept nogil
    int gs_all_finite(long m, const double* a) noexcept nogil
    int gs_pull_on
    enum: GS_PULL_WMAX
    int gs_pull_index(long n, long m, const int* start, const int* nbr, int* nin,
                      int* fill, int* ell, int wmax, double* pfa) noexcept nogil
    double gs_forces_nf_pull(long n, long m, const double* pos, const double* vel,
                             const double* prs, const int* row, const int* nbr,
                             const signed char* sh, double L, double kn, double etan,
                             int damped, double* pov, double* fb, double* pfa,
                             const int* ell, const int* nin, int w) noexcept nogil
    double gs_forces_nf_fire(long n, long m, const double* pos, const double* vel,
                             const double* prs, const int* row, const int* nbr,
                             const signed char* sh, double L, double kn, double* pov,
                             double* fb, const double* invm, double* am2, double* out,
                             double dts, double* spec, double* pfa, const int* ell,
                             const int* nin, int w) noexcept nogil
    double gs_fire_kick(long n, double dt, double* vel, const double* frc,
                        const double* invm) noexcept nogil
    double gs_fire_move(long n, double c1, double c2, double dt, double* vel,
                        double* frc, double* pos, const double* ref) noexcept nogil


cdef enum:
    ST_OK = 0
    ST_CONVERGED = 1
    ST_OVERFLOW = 2
    ST_FIRE_STUCK = 3
    ST_NONFINITE = 4

OK = ST_OK
CONVERGED = ST_CONVERGED
OVERFLOW = ST_OVERFLOW
FIRE_STUCK = ST_FIRE_STUCK
NONFINITE = ST_NONFINITE

ctypedef signed char i8

# The struct of raw pointers shared with the multi-threaded blocks in C (gs_threads.h).
cdef extern from "gs_threads.h":
    ctypedef struct Sys:
        long n
        long split[65]
        int split_nt
        double L
        double skin
        double* pos
        double* pos2
        double* vel
        double* vel2
        double* frc
        double* rad
        double* invm
        double* omg
        double* omr
        double* trq
        double* invI
        double* ref
        double* wpos
        i8* wrapk
        int* start
        int* nbr
        i8* sh
        double* hist
        int* start2
        int* nbr2
        i8* sh2
        double* hist2
        int* prow
        double* pf
        double* prs
        double* pfs
        double* pov
        double* pyt
        double* pfa
        int* ell
        int* nin
        int* ellt
        int ellw
        int ell_state
        int* chead
        int* cnext
        int* ccell
        double* cpk
        int* tstart
        int* tk
        int* xk
        int* xo
        int* tfill
        i8* bsh
        long ccap
        long cap
        long need
        long npairs
        int nthr
        double* fbuf
        double* ftmp
        double* f4
        double kn
        double etan
        double kt
        double etat
        double mu
        int frictional
        double rmax_ref
        double rmax_cur
        double dmean
        double ovsum
        double ov2sum
        double ytsum
        long ncont
        long nbuilds
        int sums_dirty
        int ov_skip
        int last_mode
        double est1[2]
        double estT[2]
        long since[2]
        long measT[2]
        double tbuild
        long steps1[2]
        long stepsT[2]
        int serial_only
        long team_pid

    ctypedef struct FireCtl:
        # state, carried from block to block
        double dt               # current FIRE time step
        double alpha            # current mixing parameter
        long iteration          # iterations done (one force evaluation each)
        long n_pos              # consecutive iterations with P > 0
        long n_neg              # consecutive iterations with P <= 0
        long n_resets           # P <= 0 events so far
        double dt_largest       # largest dt reached
        double max_acc          # max |F/m| after the last iteration
        # parameters (FIRE 2.0 names)
        double dt_max
        double dt_min
        double f_inc
        double f_dec
        double alpha0
        double f_alpha
        long n_delay
        long n_neg_max
        # F.v and |F|^2 handed from chunk to chunk inside one adaptive call
        double P
        double fn2
        int sums_ok

    ctypedef int (*gs_build_fn)(Sys*) noexcept nogil
    double gs_now() noexcept nogil
    void gs_transpose(long n, long m, const int* nbr, int* tstart, int* tk,
                      int* fill) noexcept nogil
    void gs_forces_par(Sys* s, int mode, double dt) noexcept nogil
    void gs_overlaps_own(Sys* s, const double* pos, long p0, long p1) noexcept nogil
    int gs_team_here(const Sys* s) noexcept nogil
    void gs_record(Sys* s, int w, int team, double sec, long steps, int bailed) noexcept nogil
    int gs_pick(const Sys* s, int w) noexcept nogil
    int gs_bal_shuffle
    long gs_fire_split_min
    int gs_fire_split_nt
    double gs_chunk_s
    int gs_ov_writes
    int gs_fire_ahead
    long gs_fire_ahead_n
    int gs_bal_on
    int gs_md_block_par(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                        double tol, double vtol, int prep, double xt, double lam,
                        double rtol, long* done, int resume, gs_build_fn build,
                        int bail) noexcept nogil
    int gs_fire_block_par(Sys* s, long until, double tol, FireCtl* f, int resume,
                          gs_build_fn build, int bail) noexcept nogil
    ctypedef int (*gs_md_fn)(Sys*, long, double, double, int, int, double, double, int,
                             double, double, double, long*, int) noexcept nogil
    ctypedef int (*gs_fire_fn)(Sys*, long, double, FireCtl*, int) noexcept nogil
    int gs_md_adaptive(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                       double tol, double vtol, int prep, double xt, double lam,
                       double rtol, long* done, int resume, gs_md_fn serial,
                       gs_build_fn build) noexcept nogil
    int gs_fire_adaptive(Sys* s, long until, double tol, FireCtl* f, int resume,
                         gs_fire_fn serial, gs_build_fn build) noexcept nogil


# --------------------------------------------------------------------------- list
cdef extern from "gs_rigid.h":
    int gs_rigid_core(long n, long c, const int* ci, const int* cj, int* rs, int* ts,
                      int* tk, int* z, int* stack, i8* alive) noexcept nogil

cdef extern from "gs_build.h":
    int gs_scan_simd_ok() noexcept nogil
    int gs_scan_avx2_init() noexcept nogil
    int gs_simd_scan
    double gs_build_scratch
    long gs_build_team_n
    int gs_build_now(Sys* s, gs_build_fn pre, int fixed) noexcept nogil
    void gs_cell_order(long n, const double* pos, double box, long nc, long* key,
                       long* cnt, long* perm) noexcept nogil

# the list build's candidate scan (gs_build.h; the same list from each): 1 AVX-512,
# 2 AVX2, 0 the scalar loop; the widest this CPU has
_SCANS = {"scalar": 0, "avx512": 1, "avx2": 2}
_scan_ok = {"scalar": True, "avx512": bool(gs_scan_simd_ok()),
            "avx2": bool(gs_scan_avx2_init())}
_SCAN_NAMES = {v: k for k, v in _SCANS.items()}
_WIDEST_SCAN = _SCANS[next(k for k in ("avx512", "avx2", "scalar") if _scan_ok[k])]
gs_simd_scan = _WIDEST_SCAN


def simd_scan(kind=None):
    """The candidate scan of list builds: ``"avx512"``, ``"avx2"`` or ``"scalar"``.

    Each gives the same list, slot for slot.  ``kind`` None leaves the setting, False
    or ``"scalar"`` forces the scalar loop, True restores the widest this CPU has, and
    ``"avx2"`` or ``"avx512"`` takes that one where the CPU has it (else the setting
    stays); returns the scan in force.  Not thread-safe: for tests and benchmarks,
    between engine calls.
    """
    global gs_simd_scan
    if kind is True:
        gs_simd_scan = _WIDEST_SCAN
    elif kind is False:
        gs_simd_scan = 0
    elif kind is not None:
        if kind not in _SCANS:
            raise ValueError(f"kind must be one of {sorted(_SCANS)}, True, False or "
                             f"None, got {kind!r}")
        if _scan_ok[kind]:
            gs_simd_scan = _SCANS[kind]
    return _SCAN_NAMES[gs_simd_scan]

# 1: the pair loops, the MD step's fused second kick and drift and the frictional
# half-step passes run their hand-written AVX2 forms (gs_avx2.h, the reference loops'
# bits): the default on a CPU with AVX2 but no AVX-512, where the compiler's pair loops
# run one pair at a time, and on an AMD CPU with AVX-512, where its loops' gathers are
# slower than the AVX2 forms' loads; ``GRANSTOCH_PAIR_LOOPS`` ("avx2", "compiler" or
# "auto", the default) overrides the choice for the process, e.g. to time both on a CPU
# where only one has been measured
def _pair_loops_at_import():
    raw = os.environ.get("GRANSTOCH_PAIR_LOOPS", "").strip().lower()
    if raw in ("", "auto"):
        return gs_avx2_default()
    if raw == "compiler":
        return 0
    if raw == "avx2":
        if not gs_avx2_usable():
            raise ValueError("GRANSTOCH_PAIR_LOOPS='avx2', but this CPU has no AVX2")
        return 1
    raise ValueError(f"GRANSTOCH_PAIR_LOOPS must be 'auto', 'avx2' or 'compiler', "
                     f"got {raw!r}")


gs_use_avx2 = _pair_loops_at_import()
# with the AVX2 loops on a CPU with AVX-512 (F, DQ): the frictionless pair loop eight
# pairs at a time (gs_pairs_nf_x8, the same bits)
gs_use_x8 = 1 if (gs_use_avx2 == 1 and gs_x8_ok()) else 0


def x8_pair_loop(enable=None):
    """Whether the hand-written frictionless pair loop runs eight pairs at a time with
    AVX-512 (gs_avx2.h, the same bits as four at a time).

    On by default where the AVX2 loops run (:func:`avx2_loops`) on a CPU with AVX-512F
    and AVX-512DQ (an AMD Zen 4, say); ``enable`` False keeps four at a time, True
    takes eight wherever the CPU can, None leaves it; returns the setting in force.
    Not thread-safe: for tests and benchmarks, between engine calls.
    """
    global gs_use_x8
    if enable is not None:
        gs_use_x8 = 1 if (enable and gs_x8_ok()) else 0
    return gs_use_x8 == 1


def avx2_loops(enable=None):
    """Whether the hot loops run their hand-written AVX2 forms (the same bits).

    The default where the CPU has AVX2 but not AVX-512, and on AMD CPUs with AVX-512
    (slow gathers); the environment variable ``GRANSTOCH_PAIR_LOOPS`` ("avx2",
    "compiler") sets it for a whole process at import.  ``enable`` False forces the
    reference loops, True the AVX2 forms wherever the CPU has AVX2 (also beside
    AVX-512, for tests), None leaves it; returns the setting in force.  Not
    thread-safe: for tests, between engine calls.
    """
    global gs_use_avx2
    if enable is not None:
        gs_use_avx2 = 1 if (enable and gs_avx2_usable()) else 0
    return gs_use_avx2 == 1


# 1: engines with nthreads > 1 always run the team (set_thread_policy)
cdef int _fixed_policy = 0


cdef int _build_pre(Sys* s) noexcept nogil:
    """Run by thread 0 before a list build: the overlap sums of the old list."""
    _sums(s)
    return 0


cdef int build(Sys* s) noexcept nogil:
    """Rebuild the neighbour list (and carry frictional history). Status 0 or OVERFLOW.

    gs_list_build (gs_build.h), with the engine's team where it runs here (the same
    list); the team blocks call it on their own threads.  Timed into ``s.tbuild``: the
    thread-count choice leaves builds out of its chunk timings (a chunk that happens to
    hold one would otherwise look slow)."""
    return gs_build_now(s, _build_pre, _fixed_policy)


cdef inline double _disp2(Sys* s, long i) noexcept nogil:
    cdef double dx = s.pos[2 * i] - s.ref[2 * i]
    cdef double dy = s.pos[2 * i + 1] - s.ref[2 * i + 1]
    return dx * dx + dy * dy


cdef bint need_rebuild(Sys* s, double m2) noexcept nogil:
    """m2: max squared displacement since the build; s.rmax_cur: current largest radius."""
    cdef double lim
    lim = 0.5 * s.skin - (s.rmax_cur - s.rmax_ref if s.rmax_cur > s.rmax_ref else 0.0)
    if lim <= 0.0:
        return True
    return m2 > lim * lim


# ------------------------------------------------------------------------- forces


cdef void _zero_buffers(Sys* s) noexcept nogil:
    """Frictionless modes: zero the force buffers (and the torques of a frictional
    engine, which the frictionless law leaves at zero)."""
    cdef long n = s.n
    if s.frictional:
        memset(s.trq, 0, n * sizeof(double))
    memset(s.frc, 0, 2 * n * sizeof(double))


cdef void _rows_frictionless(Sys* s, long i0, long i1, double* fb, bint damped,
                             double* acc) noexcept nogil:
    """Rows i0..i1-1 of the half list into force buffer fb; acc[2] <- contacts.

    SIMD pair loop and flat scatter in list order, block by block (gs_forces_nf): the
    order of the former row-by-row kernel, hence the same bits.
    """
    cdef const int* start = s.start
    cdef double* pov = NULL if s.ov_skip else s.pov
    if i0 == 0 and i1 == s.n and _pull_ready(s):
        acc[2] = gs_forces_nf_pull(s.n, start[s.n], s.pos, s.vel, s.prs, s.prow, s.nbr,
                                   s.sh, s.L, s.kn, s.etan, damped, pov, fb, s.pfa,
                                   s.ell, s.nin, s.ellw)
        return
    acc[2] = gs_forces_nf(start[i0], start[i1], s.pos, s.vel, s.prs, s.prow, s.nbr,
                          s.sh, s.L, s.kn, s.etan, damped, pov, fb)


# the largest engine that holds the pull form's arrays (20 bytes a pair, 4 GS_PULL_WMAX
# a particle).  Above it the per-pair forces no longer stay in the caches between the
# pair loop and the pull: one-thread MD on a 2-core AMD EPYC Zen 4 guest (32 MB L3),
# pull against scatter, alternating in one process: 1.16x faster at N = 8192, 1.14x at
# 73728, 1.04x at 131072, 0.88x at 204800 and 0.84x at 294912
cdef long GS_PULL_MAX_N = 131072


cdef inline bint _pull_ready(Sys* s) noexcept nogil:
    """Whether the one-thread frictionless force pass runs in the pull form now; forms
    its slots on first use after a build (gs_pull_index, O(pairs))."""
    cdef int w
    if s.ell == NULL or not gs_pull_on:
        return False
    if s.ell_state == 0:
        w = gs_pull_index(s.n, s.start[s.n], s.start, s.nbr, s.nin, s.nin + s.n, s.ell,
                          GS_PULL_WMAX, s.pfa)
        s.ellw = w
        s.ell_state = 1 if w > 0 else -1
    return s.ell_state == 1


def pull_scatter(enable=None):
    """Whether one-thread frictionless force passes collect each particle's force in a
    register from per-pair forces (the "pull" form; the same bits as the scatter).

    On by default for engines that hold its arrays (see ``Engine``); ``enable`` False
    keeps the scatter in every engine, None leaves it; returns the setting.  Not
    thread-safe: for tests and benchmarks, between engine calls.
    """
    global gs_pull_on
    if enable is not None:
        gs_pull_on = 1 if enable else 0
    return gs_pull_on == 1


cdef void _rows_frictional(Sys* s, long i0, long i1, double* f4, double dt,
                           double* acc) noexcept nogil:
    """Rows i0..i1-1, frictional law (SIMD pair loop, then the scatter of force and
    f_t . t into the (N, 4) accumulators f4, block by block); acc[2] <- contacts."""
    cdef const int* start = s.start
    acc[2] = gs_forces_fr(start[i0], start[i1], s.pos, s.vel, s.omr, s.prs, s.prow,
                          s.nbr, s.sh, s.L, s.kn, s.etan, s.kt, s.etat, s.mu, dt,
                          s.hist, s.pov, s.pyt, f4)


cdef void _pair_sums(Sys* s, int mode) noexcept nogil:
    """s.ovsum, s.ov2sum, s.ytsum of the last force evaluation (list order, as before)."""
    cdef long k, m = s.npairs
    cdef double ovs = 0.0, ov2 = 0.0, yts = 0.0, ov
    cdef const double* pov = s.pov
    for k in range(m):
        ov = pov[k]
        ovs += ov
        ov2 += ov * ov
    if mode == 2:
        for k in range(m):
            yts += s.pyt[k]
    s.ovsum = ovs
    s.ov2sum = ov2
    s.ytsum = yts
    s.sums_dirty = 0


cdef inline void _sums(Sys* s) noexcept nogil:
    if s.sums_dirty:
        _pair_sums(s, s.last_mode)


cdef inline bint _team_forces(Sys* s) noexcept nogil:
    """True where a standalone force evaluation runs on the team (gs_threads.h, with the
    one-thread bits): always with the policy "fixed", else when the timed MD or FIRE
    blocks measured the team faster (FIRE's iterations are mostly force passes: a
    relaxation's first forces then go to the team too); never inside a one-thread
    chunk."""
    return (s.nthr > 1 and not s.serial_only
            and (_fixed_policy or 0.0 < s.estT[0] < s.est1[0]
                 or (s.est1[0] == 0.0 and 0.0 < s.estT[1] < s.est1[1]))
            and gs_team_here(s))


cdef void _fr_pairs(Sys* s, double dt, bint clean=False) noexcept nogil:
    """One thread, frictional law: the pair loop into the (N, 4) accumulators, which the
    caller unpacks (gs_unpack_fr, or the fused second half kick); omr must be current.
    ``clean``: the accumulators are zero already (the fused kick left them so)."""
    cdef double acc[4]
    if not clean:
        memset(s.f4, 0, 4 * s.n * sizeof(double))
    _rows_frictional(s, 0, s.n, s.f4, dt, acc)
    s.ncont = <long>acc[2]
    s.last_mode = 2
    s.sums_dirty = 1


cdef void _forces(Sys* s, int mode, double dt) noexcept nogil:
    cdef long n = s.n
    cdef double acc[4]
    if _team_forces(s):
        gs_forces_par(s, mode, dt)
        return
    if mode == 2:
        # omega_i R_i once per particle (the pair loop then gathers no radii)
        gs_times(n, s.omg, s.rad, s.omr)
        _fr_pairs(s, dt)
        gs_unpack_fr(n, s.f4, s.rad, s.frc, s.trq)
        return
    _zero_buffers(s)
    _rows_frictionless(s, 0, n, s.frc, mode == 1, acc)
    s.ncont = <long>acc[2]
    # the overlap sums are taken on demand from the per-pair buffers (_sums)
    s.last_mode = mode
    s.sums_dirty = 1


cdef void _forces_nf_clean(Sys* s, int mode) noexcept nogil:
    """One thread, frictionless law, into force buffers that gs_kick2_drift left zero
    (the torques of a frictional engine are zeroed here)."""
    cdef double acc[4]
    if s.frictional:
        memset(s.trq, 0, s.n * sizeof(double))
    _rows_frictionless(s, 0, s.n, s.frc, mode == 1, acc)
    s.ncont = <long>acc[2]
    s.last_mode = mode
    s.sums_dirty = 1


cdef void _forces_nf_clean_fire(Sys* s, double* sums, double* am2, double dts,
                                double* spec) noexcept nogil:
    """_forces_nf_clean (conservative law) with FIRE's sums taken in the same pass
    (gs_forces_nf_fire): sums[0] = F.v, sums[1] = |F|^2, am2 = max |F/m|^2; with spec
    (not NULL) also the next kick formed ahead with step dts into spec, sums[2] = its
    sum of |v'|^2."""
    if s.frictional:
        memset(s.trq, 0, s.n * sizeof(double))
    cdef bint pull = _pull_ready(s)
    s.ncont = <long>gs_forces_nf_fire(s.n, s.start[s.n], s.pos, s.vel, s.prs, s.prow,
                                      s.nbr, s.sh, s.L, s.kn,
                                      NULL if s.ov_skip else s.pov, s.frc, s.invm, am2,
                                      sums, dts, spec, s.pfa, s.ell if pull else NULL,
                                      s.nin, s.ellw)
    s.last_mode = 0
    s.sums_dirty = 1


cdef inline void forces_frictionless(Sys* s, bint damped) noexcept nogil:
    _forces(s, 1 if damped else 0, 0.0)


cdef inline void compute_forces(Sys* s, int mode, double dt) noexcept nogil:
    # mode 0: conservative frictionless, 1: damped frictionless, 2: frictional
    _forces(s, mode, dt)


cdef inline int rebuild_if_needed(Sys* s, double m2, bint resume) noexcept nogil:
    # on resume after OVERFLOW the list is invalid: always rebuild
    if resume or need_rebuild(s, m2):
        return build(s)
    return ST_OK


# -------------------------------------------------------------------- integrators
cdef inline int vv_step(Sys* s, double dt, double gam, int mode, int resume, double* am2,
                        double* vm2, bint* clean) noexcept nogil:
    """One velocity-Verlet step with contact forces (mode) and background damping ``gam``.

    Background damping is integrated semi-implicitly in the second half kick
    (v <- (v + dt/2 a) / (1 + gam dt/2)), so any gam >= 0 is stable.  On return
    ``am2`` / ``vm2`` hold max |F/m|^2 and max |v|^2 (frictional: also (R alpha)^2 and
    (R omega)^2).  Status ST_OK, or ST_OVERFLOW with the step interrupted after the drift:
    re-enter with ``resume`` = 1 to rebuild and finish it.  ``clean``: in, the
    frictional accumulators are zero (the previous step of the same block left them
    so); out, whether this step did.
    """
    cdef long n = s.n
    cdef int st
    cdef bint fr = (mode == 2)
    cdef bint fused = fr and not _team_forces(s)
    cdef double h = 0.5 * dt, c2 = 1.0 / (1.0 + h * gam), m2 = 0.0
    cdef double mx[2]
    if not resume:
        if fused:
            # kick, drift, spin kick and omega R in one pass (gs_kick_drift_fr)
            m2 = gs_kick_drift_fr(n, h, dt, gam, s.vel, s.frc, s.invm, s.pos, s.ref,
                                  s.omg, s.trq, s.invI, s.rad, s.omr)
        else:
            m2 = gs_kick_drift(n, h, dt, gam, s.vel, s.frc, s.invm, s.pos, s.ref)
            if fr:
                gs_spin_kick(n, h, gam, s.omg, s.trq, s.invI)
    st = rebuild_if_needed(s, m2, resume)
    if st != ST_OK:
        return st
    if fused:
        if resume:
            gs_times(n, s.omg, s.rad, s.omr)     # (the same values)
        _fr_pairs(s, dt, clean[0] and not resume)
        gs_unpack_kick2_fr(n, h, c2, s.f4, s.rad, s.frc, s.trq, s.vel, s.invm, s.omg,
                           s.invI, mx)
        clean[0] = True
    else:
        clean[0] = False
        compute_forces(s, mode, dt)
        gs_kick2(n, h, c2, s.vel, s.frc, s.invm, mx)
        if fr:
            gs_spin_kick2(n, h, c2, s.omg, s.trq, s.invI, s.rad, mx)
    am2[0] = mx[0]
    vm2[0] = mx[1]
    return ST_OK


cdef int md_block(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                  double tol, double vtol, long* done, int resume) noexcept nogil:
    """Up to ``nsteps`` velocity-Verlet steps (``done`` counts them).

    ``conv``: stop with CONVERGED once every |F/m| < tol and every |v| < vtol (frictional:
    also R |alpha| < tol and R |omega| < vtol).
    """
    cdef int st
    cdef double am2 = 0.0, vm2 = 0.0, tol2 = tol * tol, vtol2 = vtol * vtol
    cdef bint clean = False
    if not conv and mode != 2:
        return _md_block_fused(s, nsteps, dt, gam, mode, done, resume)
    while done[0] < nsteps:
        st = vv_step(s, dt, gam, mode, resume, &am2, &vm2, &clean)
        resume = 0
        if st != ST_OK:
            return st
        done[0] += 1
        if not (am2 < 1e300 and vm2 < 1e300):
            return ST_NONFINITE
        if conv and am2 < tol2 and vm2 < vtol2:
            return ST_CONVERGED
    return ST_OK


cdef inline bint _ov_skip(bint not_last) noexcept nogil:
    """Whether a one-thread force pass leaves the per-pair overlaps out: a pass before
    the last one its block plans (_overlap_writes "last"), every pass ("end"), none
    ("every"); the block then takes them at its end (gs_overlaps_own, the pair loop's
    arithmetic: the same bits)."""
    return gs_ov_writes == 2 or (gs_ov_writes == 1 and not_last)


cdef int _md_block_fused(Sys* s, long nsteps, double dt, double gam, int mode, long* done,
                         int resume) noexcept nogil:
    """md_block for plain frictionless MD (no stopping test): the second half kick of a
    step and the first half of the next run as one pass (gs_kick2_drift), the same bits
    as vv_step after vv_step; the block's last step ends with its own kick.  As there,
    OVERFLOW interrupts a step after its drift (re-enter with ``resume`` = 1).  A
    non-finite step is reported after the next drift (the state is lost either way)."""
    cdef long n = s.n
    cdef int st
    cdef double h = 0.5 * dt, c2 = 1.0 / (1.0 + h * gam), m2 = 0.0
    cdef double mx[2]
    cdef bint clean = False      # gs_kick2_drift zeroed the forces
    if done[0] >= nsteps:
        return ST_OK
    cdef bint stale
    if not resume:
        m2 = gs_kick_drift(n, h, dt, gam, s.vel, s.frc, s.invm, s.pos, s.ref)
    while True:
        st = rebuild_if_needed(s, m2, resume)
        resume = 0
        if st != ST_OK:
            return st
        # the overlaps in the last step's pass only (gs_overlaps_own)
        s.ov_skip = _ov_skip(done[0] + 1 < nsteps)
        if clean and not _team_forces(s):
            _forces_nf_clean(s, mode)
        else:
            compute_forces(s, mode, dt)
        stale = s.ov_skip
        s.ov_skip = 0
        done[0] += 1
        if done[0] >= nsteps:
            if stale:
                gs_overlaps_own(s, s.pos, 0, n)
            gs_kick2(n, h, c2, s.vel, s.frc, s.invm, mx)
            return ST_OK if (mx[0] < 1e300 and mx[1] < 1e300) else ST_NONFINITE
        m2 = gs_kick2_drift(n, h, c2, dt, gam, s.vel, s.frc, s.invm, s.pos, s.ref, mx)
        clean = True
        if not (mx[0] < 1e300 and mx[1] < 1e300):
            return ST_NONFINITE


cdef int rescale_block(Sys* s, long nsteps, double dt, double gam, int mode, double tol,
                       double xt, double lam, double rtol, long* done,
                       int resume) noexcept nogil:
    """The paper's radius-rescaling protocol: velocity-Verlet steps, each followed by
    R_i <- R_i (1 + (xt - x_m/d) / lam) for every particle.

    ``xt``, ``lam`` and ``tol`` are in units of the current mean diameter d = s.dmean (a
    length scale that the same factor multiplies).  Stops with CONVERGED once every
    |F/m| < tol d and |x_m/d - xt| < rtol xt (velocities are not tested).
    """
    cdef long n = s.n, i
    cdef int st
    cdef double am2 = 0.0, vm2 = 0.0, xm, fac, tol2 = tol * tol
    cdef bint clean = False
    while done[0] < nsteps:
        st = vv_step(s, dt, gam, mode, resume, &am2, &vm2, &clean)
        resume = 0
        if st != ST_OK:
            return st
        done[0] += 1
        if not (am2 < 1e300 and vm2 < 1e300):
            return ST_NONFINITE
        _sums(s)
        xm = (s.ovsum / s.ncont if s.ncont > 0 else 0.0) / s.dmean
        if am2 < tol2 * s.dmean * s.dmean and fabs(xm - xt) < rtol * xt:
            return ST_CONVERGED
        fac = 1.0 + (xt - xm) / lam
        s.dmean *= fac
        for i in range(n):
            s.rad[i] *= fac
        gs_pair_radii(s.npairs, s.prow, s.nbr, s.rad, s.prs)
        s.rmax_cur *= fac
    return ST_OK


cdef int fire_block(Sys* s, long until, double tol, FireCtl* f, int resume) noexcept nogil:
    """FIRE 2.0 (Guenole et al. 2020, Alg. 2) with semi-implicit Euler, frictionless,
    until ``f.iteration`` reaches ``until``.  The mixing uses |v| |F| without any epsilon.

    The iterations may leave their velocities in the second buffer (s.vel2: the kick
    formed ahead, gs_fire_terms_kick_part); they are copied back before this returns.
    """
    cdef double* v0 = s.vel
    cdef double* v1 = s.vel2
    cdef int st = _fire_iterations(s, until, tol, f, resume)
    if s.vel != v0:
        memcpy(v0, s.vel, 2 * s.n * sizeof(double))
    s.vel = v0
    s.vel2 = v1
    return st


cdef int _fire_iterations(Sys* s, long until, double tol, FireCtl* f,
                          int resume) noexcept nogil:
    """fire_block's iterations; the velocities in s.vel, which may point to either
    buffer on return."""
    global gs_fire_ahead_n
    cdef long n = s.n, i
    cdef int st
    cdef double P, vn2, fn2, c1, c2, dt, alpha, am2, tol2 = tol * tol, m2, dts
    cdef double* vt
    cdef bint ahead = False     # the last force pass formed the kick ahead (s.vel2)
    cdef bint fused
    cdef double dtmax = f.dt_max, dtmin = f.dt_min, finc = f.f_inc, fdec = f.f_dec
    cdef double alpha0 = f.alpha0, falpha = f.f_alpha
    cdef long ndelay = f.n_delay, nnegmax = f.n_neg_max
    cdef double sums[3]
    cdef bint clean = False     # gs_fire_move zeroed the forces
    cdef bint stale = False     # the last force pass left the overlaps out
    dt = f.dt
    alpha = f.alpha
    P = 0.0
    fn2 = 0.0
    if not resume and f.sums_ok:
        # the previous chunk of the same adaptive call formed them (gs_fire_adaptive)
        P = f.P
        fn2 = f.fn2
    elif not resume:
        gs_fire_terms(n, s.frc, s.vel, s.invm, sums)
        P = sums[0]
        fn2 = sums[1]
    while f.iteration < until:
        m2 = 0.0
        if not resume:
            # P = F(t).v(t) and |F(t)|^2 come from the pass after the last force call
            if P > 0.0:
                f.n_pos += 1
                f.n_neg = 0
                if f.n_pos > ndelay:
                    dt = dt * finc
                    if dt > dtmax:
                        dt = dtmax
                    alpha = alpha * falpha
            else:
                f.n_pos = 0
                f.n_neg += 1
                if f.n_neg > nnegmax:
                    f.dt = dt
                    f.alpha = alpha
                    if stale:
                        gs_overlaps_own(s, s.pos, 0, n)
                    f.P = P
                    f.fn2 = fn2
                    return ST_FIRE_STUCK
                if f.iteration >= ndelay:
                    if dt * fdec >= dtmin:
                        dt = dt * fdec
                    alpha = alpha0
                f.n_resets += 1
                for i in range(2 * n):
                    s.pos[i] -= 0.5 * dt * s.vel[i]
                    s.vel[i] = 0.0
            # semi-implicit Euler: v(t+dt) = v(t) + dt F(t)/m, then the FIRE mixing
            if P > 0.0 and ahead:
                # the force pass formed this kick already, with this dt
                vt = s.vel
                s.vel = s.vel2
                s.vel2 = vt
                vn2 = sums[2]
                gs_fire_ahead_n += 1
            else:
                vn2 = gs_fire_kick(n, dt, s.vel, s.frc, s.invm)
            if fn2 > 0.0:
                c1 = 1.0 - alpha
                c2 = alpha * sqrt(vn2) / sqrt(fn2)
            else:
                c1 = 1.0
                c2 = 0.0
            m2 = gs_fire_move(n, c1, c2, dt, s.vel, s.frc, s.pos, s.ref)
            clean = True
            if dt > f.dt_largest:
                f.dt_largest = dt
        st = rebuild_if_needed(s, m2, resume)
        resume = 0
        if st != ST_OK:
            f.dt = dt
            f.alpha = alpha
            return st
        f.iteration += 1
        # the overlaps in the pass of the last iteration planned only; a block that
        # stops earlier takes them before it returns
        s.ov_skip = _ov_skip(f.iteration < until)
        # the next iteration's dt if F.v > 0 (as decided at the loop's top)
        dts = dt
        if f.n_pos + 1 > ndelay:
            dts = dt * finc
            if dts > dtmax:
                dts = dtmax
        fused = clean and not _team_forces(s)
        ahead = gs_fire_ahead and fused and f.iteration < until
        if fused:
            # forces into the buffers gs_fire_move zeroed, FIRE's sums in the same pass
            # (and the next kick, where the block goes on)
            _forces_nf_clean_fire(s, sums, &am2, dts, s.vel2 if ahead else NULL)
        else:
            forces_frictionless(s, False)
            am2 = gs_fire_terms(n, s.frc, s.vel, s.invm, sums)
        stale = s.ov_skip
        s.ov_skip = 0
        P = sums[0]
        fn2 = sums[1]
        f.max_acc = sqrt(am2)
        if not (am2 < 1e300):
            f.dt = dt
            f.alpha = alpha
            return ST_NONFINITE
        if am2 < tol2:
            f.dt = dt
            f.alpha = alpha
            if stale:
                gs_overlaps_own(s, s.pos, 0, n)
            f.P = P
            f.fn2 = fn2
            return ST_CONVERGED
    f.dt = dt
    f.alpha = alpha
    if stale:
        gs_overlaps_own(s, s.pos, 0, n)
    f.P = P
    f.fn2 = fn2
    return ST_OK


# thread-count policy of the multi-threaded engines: 0 = "auto" (timed chunks, one
# thread or the team, whichever is faster), 1 = "fixed" (always the team)
# measured seconds per particle-step, kept across engines of the same size and team:
# {(threads, N.bit_length()): (est1 md, est1 fire, estT md, estT fire, since md, fire,
#  timed team chunks behind estT md, fire)}
_RATES = {}


def set_thread_policy(policy):
    """Choose how engines with ``nthreads > 1`` use their threads.

    Parameters
    ----------
    policy : {"auto", "fixed"}
        "auto" (default): blocks of steps run in timed chunks with one thread or with
        all ``nthreads``, whichever is measured faster (a busy machine or a small system
        falls back to one thread); "fixed": always all ``nthreads``.  Results are the
        same, bit for bit, either way.

    Returns
    -------
    str
        The previous policy.
    """
    global _fixed_policy
    if policy not in ("auto", "fixed"):
        raise ValueError(f"policy must be 'auto' or 'fixed', got {policy!r}")
    old = "fixed" if _fixed_policy else "auto"
    _fixed_policy = 1 if policy == "fixed" else 0
    return old


def set_range_policy(policy):
    """Choose how the MD and FIRE teams split the particles between their threads.

    Parameters
    ----------
    policy : {"moving", "equal"}
        "moving" (default): every 16 steps the ranges move towards shares in
        proportion to the threads' measured speeds (cores whose speeds wander apart,
        as on a virtual machine, then finish a step together); "equal": N / threads
        particles each, always.  Results are the same, bit for bit, either way; the
        switch is there to measure the one against the other.

    Returns
    -------
    str
        The previous policy.
    """
    global gs_bal_on
    if policy not in ("moving", "equal"):
        raise ValueError(f"policy must be 'moving' or 'equal', got {policy!r}")
    old = "moving" if gs_bal_on else "equal"
    gs_bal_on = 1 if policy == "moving" else 0
    return old


def _pick_chunk(double est1, double estT, long since, long measT):
    """Tests only: the thread-count choice (gs_pick) for the next chunk from the
    estimates [s per particle-step], the chunks run since the slower choice was last
    timed and the timed team chunks behind ``estT``; returns 1 (the team) or 0 (one
    thread)."""
    cdef Sys s
    memset(&s, 0, sizeof(Sys))
    s.est1[0] = est1
    s.estT[0] = estT
    s.since[0] = since
    s.measT[0] = measT
    return gs_pick(&s, 0)


def _record_chunk(double est1, double estT, long since, int team, double sec, long steps,
                  long n, int bailed):
    """Tests only: the thread-count choice's estimates [s per particle-step] after one
    timed chunk (gs_record) of ``steps`` steps of ``n`` particles that took ``sec``
    seconds, with one thread (``team`` 0) or the team, ``bailed`` if a slow step cut it
    short; returns (est1, estT, since)."""
    cdef Sys s
    memset(&s, 0, sizeof(Sys))
    s.n = n
    s.est1[0] = est1
    s.estT[0] = estT
    s.since[0] = since
    gs_record(&s, 0, team, sec, steps, bailed)
    return s.est1[0], s.estT[0], s.since[0]


def _overlap_writes(when=None):
    """Tests and benchmarks only: when the plain MD and FIRE blocks (one thread and
    team) write the per-pair overlaps (gs_threads.h): "last" (default) in the last force
    pass they plan,
    "every" in every pass, "end" in none, every block then takes them at its end;
    returns the old setting (``when`` None: unchanged).  All give the same bits.  Not
    thread-safe: between engine calls."""
    global gs_ov_writes
    names = ("every", "last", "end")
    old = names[gs_ov_writes]
    if when is not None:
        if when not in names:
            raise ValueError(f"when must be one of {names}, got {when!r}")
        gs_ov_writes = names.index(when)
    return old


def _fire_ahead(on=None):
    """Tests and benchmarks only: whether FIRE's force passes form the next kick ahead
    (True, default) or every iteration runs its own kick pass (False); returns the old
    setting (``on`` None: unchanged).  Both give the same bits.  Not thread-safe:
    between engine calls."""
    global gs_fire_ahead
    old = bool(gs_fire_ahead)
    if on is not None:
        if not isinstance(on, (bool, np.bool_)):
            raise TypeError(f"on must be True, False or None, got {on!r}")
        gs_fire_ahead = 1 if on else 0
    return old


def _fire_ahead_count():
    """Tests only: FIRE iterations that took the kick formed ahead since the last call
    (one-thread blocks and teams); resets the count."""
    global gs_fire_ahead_n
    c = int(gs_fire_ahead_n)
    gs_fire_ahead_n = 0
    return c


def _build_scratch(fraction=None):
    """Tests only: the part of its share of the scratch each thread t > 0 of a team's
    list build scans its rows into (1.0, default); less makes rows overflow their slice
    and be scanned again in place (gs_list_build).  The same list either way.  Returns
    the old value (``fraction`` None: unchanged).  Not thread-safe: between engine
    calls."""
    global gs_build_scratch
    old = float(gs_build_scratch)
    if fraction is not None:
        f = float(fraction)
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        gs_build_scratch = f
    return old


def _team_build_count():
    """Tests only: list builds run by a team of two or more threads since the last call
    (in the team blocks and standalone); resets the count."""
    global gs_build_team_n
    c = int(gs_build_team_n)
    gs_build_team_n = 0
    return c


def _chunk_seconds(seconds=None):
    """Tests only: the length [s] of the thread-count choice's timed chunks (default
    16e-3; a short one makes a run switch between one thread and the team every few
    steps); returns the old value (``seconds`` None: unchanged).  Not thread-safe:
    between engine calls."""
    global gs_chunk_s
    old = gs_chunk_s
    if seconds is not None:
        gs_chunk_s = check_positive("seconds", seconds)
    return old


def _fire_split_min(n=None, threads=None):
    """Tests and benchmarks only: the particle count and the thread count from which
    the FIRE team splits its lane sums between the threads (one more barrier per sum,
    each thread reading a share of the terms) instead of every thread continuing thread
    0's lane chains (gs_threads.h, "the chain"); returns the old ``(n, threads)``
    (None: unchanged).  Both give the same bits.  Not thread-safe: between engine
    calls."""
    global gs_fire_split_min, gs_fire_split_nt
    old = (gs_fire_split_min, gs_fire_split_nt)
    if n is not None:
        gs_fire_split_min = check_int("n", n, 0)
    if threads is not None:
        gs_fire_split_nt = check_int("threads", threads, 2)
    return old


def _shuffle_ranges(enable):
    """Tests only: the teams move their particle ranges to skewed places at every
    rebalancing window, whatever the timings (gs_rebalance); returns the old setting.
    Not thread-safe: between engine calls."""
    global gs_bal_shuffle
    old = gs_bal_shuffle != 0
    gs_bal_shuffle = 1 if enable else 0
    return old


#: Below this many particles ``threads=None`` means one thread, and above it at most one
#: thread per this many particles: on the 2-core machine of benchmarks/README.md the
#: team of 2 already pays at N = 4096 (MD 1.27x, a FIRE re-relaxation 1.02x, a
#: preparation 1.18x; 1.65x / 1.32x / 1.38x at N = 8192), and a team of 16 on 4096
#: particles would mostly wait at its barriers.
AUTO_MIN_PARTICLES = 4096
PARTICLES_PER_THREAD = 2048


def usable_cores():
    """CPU cores this process may run on (its affinity mask, else ``os.cpu_count()``).

    Returns
    -------
    int
        >= 1.  ``OMP_NUM_THREADS`` (its first value), when set, caps it.
    """
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    env = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    if env.isdigit() and int(env) > 0:
        n = min(n, int(env))
    return max(1, n)


def auto_threads(long n):
    """The thread count ``threads=None`` gives for ``n`` particles.

    Parameters
    ----------
    n : int
        Particles.

    Returns
    -------
    int
        1 below :data:`AUTO_MIN_PARTICLES`, else :func:`usable_cores`, at most one
        thread per :data:`PARTICLES_PER_THREAD` particles and at most 64.  The blocks
        still run with one thread whenever that is measured faster (see
        :func:`set_thread_policy`), and results are the same for every count.
    """
    if n < AUTO_MIN_PARTICLES or not GS_HAVE_OPENMP:
        return 1
    return max(1, min(64, usable_cores(), n // PARTICLES_PER_THREAD))


def resolve_threads(threads, long n):
    """``threads`` checked (an int >= 1), or :func:`auto_threads` of ``n`` for None."""
    if threads is None:
        return auto_threads(n)
    return check_threads(threads)


cdef int _md_serial(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                    double tol, double vtol, int prep, double xt, double lam, double rtol,
                    long* done, int resume) noexcept nogil:
    """One thread: md_block, or rescale_block with ``prep``."""
    if prep:
        return rescale_block(s, nsteps, dt, gam, mode, tol, xt, lam, rtol, done, resume)
    return md_block(s, nsteps, dt, gam, mode, conv, tol, vtol, done, resume)


cdef int run_md(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                double tol, double vtol, int prep, double xt, double lam, double rtol,
                long* done, int resume) noexcept nogil:
    """md_block / rescale_block (``prep``) with one thread, or in timed chunks with one
    thread or the team (gs_threads.h)."""
    if gs_team_here(s) and _fixed_policy:
        return gs_md_block_par(s, nsteps, dt, gam, mode, conv, tol, vtol, prep, xt, lam,
                               rtol, done, resume, _build_pre, 0)
    if gs_team_here(s):
        return gs_md_adaptive(s, nsteps, dt, gam, mode, conv, tol, vtol, prep, xt, lam,
                              rtol, done, resume, _md_serial, _build_pre)
    return _md_serial(s, nsteps, dt, gam, mode, conv, tol, vtol, prep, xt, lam, rtol, done,
                      resume)


cdef int run_fire(Sys* s, long until, double tol, FireCtl* f, int resume) noexcept nogil:
    """fire_block with one thread, or in timed chunks with one thread or the team."""
    if gs_team_here(s) and _fixed_policy:
        return gs_fire_block_par(s, until, tol, f, resume, _build_pre, 0)
    if gs_team_here(s):
        return gs_fire_adaptive(s, until, tol, f, resume, fire_block, _build_pre)
    return fire_block(s, until, tol, f, resume)


cdef long _listed_contacts(Sys* s, double min_overlap, int* ci, int* cj) noexcept nogil:
    """Listed pairs with overlap > min_overlap into ci, cj (npairs slots); their count.
    The overlaps are those of the force loops (gs_pair_overlaps), in list order."""
    return gs_listed_contacts(s.npairs, s.pos, s.prs, s.prow, s.nbr, s.sh, s.L,
                              min_overlap, ci, cj)


cdef void _match_springs(Sys* s, const cnp.int64_t* pairs, const double* y,
                         long m) noexcept nogil:
    """Springs y[q] of pairs (i, j) = pairs[q] into the list slot of (i, j) on the
    minimum image of the current (wrapped) positions; pairs not listed are dropped (no
    contact within the skin: no spring), a repeated pair keeps its last spring."""
    cdef long q, i, j, k
    cdef double L = s.L, imx, imy
    for q in range(m):
        i = pairs[2 * q]
        j = pairs[2 * q + 1]
        imx = -rint((s.pos[2 * j] - s.pos[2 * i]) / L)
        imy = -rint((s.pos[2 * j + 1] - s.pos[2 * i + 1]) / L)
        for k in range(s.start[i], s.start[i + 1]):
            if s.nbr[k] == j and s.sh[2 * k] == imx and s.sh[2 * k + 1] == imy:
                s.hist[2 * k] = y[2 * q]
                s.hist[2 * k + 1] = y[2 * q + 1]
                break


# ------------------------------------------------------------------ Python wrapper
def _aligned_copy(a, shape):
    """A C-contiguous float64 array of ``shape`` whose data starts on a 64-byte boundary
    (a copy of ``a``, or zeros if ``a`` is None)."""
    size = 1
    for d in shape:
        size *= d
    raw = np.zeros(size + 8) if a is None else np.empty(size + 8)
    off = (-raw.ctypes.data % 64) // 8
    out = raw[off:off + size].reshape(shape)
    if a is not None:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != tuple(shape):
            raise ValueError(f"expected an array of shape {tuple(shape)}, got {a.shape}")
        out[...] = a
    return out


cdef _readonly_view(a):
    """A read-only view of an engine buffer (it follows the engine's state)."""
    v = a.view()
    v.setflags(write=False)
    return v


cdef class Engine:
    """Buffers of one simulation plus entry points into the nogil kernels.

    This is the compiled half of the boundary: particles are in the engine's internal
    order, modes are plain ints (0 conservative frictionless, 1 damped frictionless,
    2 frictional).  Python code uses :class:`granstoch.engine.core.Engine`, which keeps the
    spatial ordering and the named modes and FIRE state.

    Parameters
    ----------
    positions : (N, 2) float64, velocities (N, 2), radii (N,), masses (N,)
    box : float
    kn, etan, kt, etat, mu : contact law
    frictional : bool
        Allocate spins, torques and history, and use the frictional kernel.
    skin : float
        Verlet skin [sigma_bar].
    nthreads : int
        OpenMP threads of the engine's blocks (1: no team buffers).  In a process
        forked from one that ran OpenMP threads the engine gets 1 (with a
        RuntimeWarning; GNU OpenMP cannot start threads there), and an engine used in
        another process than the one that built it runs its blocks on one thread; the
        results are the same.
    omegas : (N,) or None
    hist_pairs (K, 2) int, hist_springs (K, 2) float, or None: tangential springs to
        load into the list (matched by pair on the minimum image).

    Notes
    -----
    The buffers are private; :attr:`positions`, :attr:`velocities`, :attr:`force`,
    :attr:`torque`, :attr:`omegas`, :attr:`radii`, :attr:`inv_mass` and
    :attr:`inv_inertia` are read-only views of them (they follow the state as the
    kernels run).  :meth:`set_state` is the one way to change positions, velocities or
    spins from outside; radii change only through the rescaling kernel (the list keeps
    R_i + R_j per pair).  The mean diameter the rescaling kernel tracks starts at
    2 mean(R) of the radii given.
    """

    cdef Sys s
    cdef object pos, vel, vel2, frc, rad, invm, omg, omr, trq, invI, ref, wpos, wrapk
    cdef object start, nbr, sh, hist, start2, nbr2, sh2, hist2, chead, cnext
    cdef object prow, pf, prs, pfs, pov, pyt, pos2
    cdef object fbuf, ftmp, f4, ccell, cpk, tstart, tk, xk, xo, tfill, bsh
    cdef object pfa, ell, nin, ellt
    cdef bint pull
    cdef readonly int nthreads

    def __init__(self, positions, velocities, radii, masses, double box, double kn,
                 double etan, double kt, double etat, double mu, bint frictional,
                 double skin, int nthreads=1, omegas=None, hist_pairs=None,
                 hist_springs=None):
        n = radii.shape[0]
        # positions, velocities and forces on 64-byte boundaries: the threads of a FIRE
        # block own groups of 4 particles = whole cache lines of these (N, 2) arrays
        self.pos = _aligned_copy(positions, (n, 2))
        self.vel = _aligned_copy(velocities, (n, 2))
        # FIRE's second velocity buffer (the kick formed ahead, fire_block)
        self.vel2 = _aligned_copy(None, (n, 2))
        self.rad = np.array(radii, dtype=np.float64, order="C")
        m = np.asarray(masses, dtype=np.float64)
        self.invm = np.ascontiguousarray(1.0 / m)
        self.frc = _aligned_copy(None, (n, 2))
        # the team's second position buffer (its plain MD drifts into it: gs_threads.h)
        self.pos2 = _aligned_copy(None, (n, 2)) if nthreads > 1 else None
        # list-build scratch and reference positions: every build writes them before
        # anything reads them (np.empty: no page cleared at set-up)
        self.ref = np.empty((n, 2))
        self.wpos = np.empty((n, 2))
        self.wrapk = np.empty((n, 2), dtype=np.int8)
        self.start = np.zeros(n + 1, dtype=np.intc)
        # the cell arrays with 8 entries of padding (GS_SCAN_PAD: the AVX2 scan reads
        # whole passes of four past a range's end, and never uses what it read there)
        self.cnext = np.zeros(n + 8, dtype=np.intc)
        self.ccell = np.empty(n, dtype=np.intc)
        self.cpk = np.empty(3 * n + 8)
        self.cpk[3 * n:] = 0.0
        self.nthreads = _team_size(min(64, max(1, int(nthreads))))
        self.s.n = n
        self.s.L = box
        self.s.skin = skin
        self.s.kn = kn
        self.s.etan = etan
        self.s.kt = kt
        self.s.etat = etat
        self.s.mu = mu
        self.s.frictional = 1 if frictional else 0
        self.s.nthr = self.nthreads
        self.s.team_pid = os.getpid()
        self.s.nbuilds = 0
        self.s.npairs = 0
        self.s.sums_dirty = 0
        self.s.last_mode = 0
        self.s.est1[0] = self.s.est1[1] = self.s.estT[0] = self.s.estT[1] = 0.0
        self.s.since[0] = self.s.since[1] = 0
        self.s.measT[0] = self.s.measT[1] = 0
        self.s.tbuild = 0.0
        self.s.serial_only = 0
        self.s.steps1[0] = self.s.steps1[1] = self.s.stepsT[0] = self.s.stepsT[1] = 0
        # the length unit of the rescaling kernel: the mean diameter (see rescale_md)
        self.s.dmean = 2.0 * float(np.mean(self.rad))
        if frictional:
            self.omg = (np.zeros(n) if omegas is None
                        else np.array(omegas, dtype=np.float64, order="C"))
            self.trq = np.zeros(n)
            self.omr = np.empty(n)
            self.invI = np.ascontiguousarray(2.0 / (m * self.rad ** 2))
            self.start2 = np.zeros(n + 1, dtype=np.intc)
        else:
            self.omg = self.omr = self.trq = self.invI = self.start2 = np.zeros(1)
        self.fbuf = self.frc
        # frictional force + torque accumulators (N, 4) of the one-thread scatter
        self.f4 = np.zeros((n, 4)) if frictional else np.zeros(1)
        # the pull form's slots and partner counts (the one-thread frictionless force
        # pass, _pull_ready); engines above GS_PULL_MAX_N keep the scatter
        self.pull = n <= GS_PULL_MAX_N
        self.ell = np.empty(n * GS_PULL_WMAX if self.pull else 1, dtype=np.intc)
        # the team's slots (gs_pull_index_team, gs_threads.h)
        self.ellt = np.empty(n * GS_PULL_WMAX if self.pull and self.nthreads > 1 else 1,
                             dtype=np.intc)
        self.nin = np.empty(3 * n if self.pull else 1, dtype=np.intc)
        # transposed list (partner -> pairs) of the multi-threaded blocks
        self.tstart = np.zeros(n + 1 if self.nthreads > 1 else 1, dtype=np.intc)
        self.tfill = np.zeros(n if self.nthreads > 1 else 1, dtype=np.intc)
        # per-particle FIRE terms of the team blocks, lane by lane (eight lanes of
        # ceil(n / 8)): records of three of the force pass, then |v|^2 of the kick pass
        # (gs_threads.h)
        self.ftmp = np.zeros(32 * ((n + 7) // 8) if self.nthreads > 1 else 1)
        ncell_max = max(1, int(box / (2.0 * float(self.rad.max()) + skin)))
        self.chead = np.empty(max(9, (ncell_max + 2) ** 2), dtype=np.intc)
        # pairs within R_i + R_j + skin: 1.5 times the count of uniformly placed disks,
        # n rho pi E[(R_i + R_j + skin)^2] / 2 (2.4 per particle for the bidisperse
        # packings near jamming, which hold 2.7), corrected by OVERFLOW.  Not more: the
        # kernel clears every page a build touches (2 MB pages for large arrays), which
        # for a list sized 6 N cost 40 % of an engine's set-up at N = 2^20
        m1 = float(np.mean(self.rad))
        m2 = float(np.mean(self.rad * self.rad))
        est = 0.5 * n * (n / (box * box)) * np.pi * (2 * m2 + 2 * m1 * m1 + 4 * skin * m1
                                                     + skin * skin)
        self._alloc_list(max(64, int(1.5 * est) + 64), False)
        self._sync()
        # the thread-count rates this process measured at this size: the set-up build
        # and a first standalone force evaluation use the team only where it paid
        self._load_rates()
        self.build_now()
        if frictional and hist_pairs is not None and len(hist_pairs):
            self._load_history(np.asarray(hist_pairs, dtype=np.int64),
                               np.asarray(hist_springs, dtype=np.float64))

    cdef _alloc_list(self, long cap, bint keep):
        _sums(&self.s)      # the overlap sums read the per-pair buffers replaced here
        old = (self.nbr, self.sh, self.hist, self.prow, self.prs) if keep else None
        # np.empty (no zeroing, no page touched) for the per-pair arrays that a build or a
        # force pass writes before anything reads them; only the springs start at zero
        self.nbr = np.empty(cap, dtype=np.intc)
        self.sh = np.empty((cap, 2), dtype=np.int8)
        # keep the old rows: the frictional rebuild matches springs against them
        k = min(old[0].shape[0], cap) if keep else 0
        if k:
            self.nbr[:k] = old[0][:k]
            self.sh[:k] = old[1][:k]
        self.prow = np.empty(cap, dtype=np.intc)
        # per-pair forces: only the frictional team's outgoing pairs use them (one
        # thread, and each thread of a team, scatters each block from an L1 buffer:
        # gs_forces_nf, gs_forces_own, gs_fr_own; the pull form has its own, pfa)
        team = self.nthreads > 1
        self.pf = np.empty(2 * cap if team and self.s.frictional else 2)
        self.prs = np.empty(cap)
        self.pov = np.empty(cap)
        # the pull form's per-pair forces and the +0.0 pair after the last (which every
        # build writes; a resize without one here)
        self.pfa = np.empty(2 * cap + 2 if self.pull else 2)
        if self.pull and k:
            self.pfa[2 * self.s.npairs:2 * self.s.npairs + 2] = 0.0
        self.s.ell_state = 0
        old_tk = self.tk if keep else None
        self.tk = np.empty(cap if self.nthreads > 1 else 1, dtype=np.intc)
        # the team's incoming pairs, each thread in the part of tk's index range that
        # belongs to its particles (gs_xin_update); written before they are read
        self.xk = np.empty(cap if self.nthreads > 1 else 1, dtype=np.intc)
        self.xo = np.empty(cap if self.nthreads > 1 and self.s.frictional else 1,
                           dtype=np.intc)
        # a team build's scratch: the image shifts of the rows of threads t > 0 (their
        # partners and rows go to tk and xk, free during a build)
        self.bsh = np.empty((cap if self.nthreads > 1 else 1, 2), dtype=np.int8)
        if k and self.nthreads > 1:
            # the transposed list of the kept rows (reserve without rebuild; after an
            # OVERFLOW tk holds a team build's scratch, and the rebuild that follows
            # rewrites it)
            self.tk[:k] = old_tk[:k]
        if k:
            # the flat per-pair form stays valid for the kept rows (reserve without
            # rebuild; after an OVERFLOW the rebuild that follows rewrites it)
            self.prow[:k] = old[3][:k]
            self.prs[:k] = old[4][:k]
        if self.s.frictional:
            self.pfs = np.empty(cap if team else 1)
            self.pyt = np.empty(cap)
        else:
            self.pfs = self.pyt = np.zeros(1)
        if self.s.frictional:
            self.hist = np.zeros((cap, 2))
            self.nbr2 = np.empty(cap, dtype=np.intc)
            self.sh2 = np.empty((cap, 2), dtype=np.int8)
            self.hist2 = np.empty((cap, 2))
            if k:
                self.hist[:k] = old[2][:k]
        else:
            self.hist = self.nbr2 = self.sh2 = self.hist2 = np.zeros(1)
        self.s.cap = cap

    cdef void _sync(self):
        cdef double[:, ::1] pos = self.pos
        cdef double[:, ::1] vel = self.vel
        cdef double[:, ::1] vel2 = self.vel2
        cdef double[:, ::1] frc = self.frc
        cdef double[::1] rad = self.rad
        cdef double[::1] invm = self.invm
        cdef double[::1] omg = self.omg
        cdef double[::1] omr = self.omr
        cdef double[::1] trq = self.trq
        cdef double[::1] invI = self.invI
        cdef double[:, ::1] ref = self.ref
        cdef double[:, ::1] wpos = self.wpos
        cdef i8[:, ::1] wrapk = self.wrapk
        cdef int[::1] start = self.start
        cdef int[::1] nbr = self.nbr
        cdef i8[:, ::1] sh = self.sh
        cdef double[::1] hist = self.hist.reshape(-1)
        cdef int[::1] start2 = self.start2 if self.s.frictional else self.start
        cdef int[::1] nbr2 = self.nbr2 if self.s.frictional else self.nbr
        cdef i8[:, ::1] sh2 = self.sh2 if self.s.frictional else self.sh
        cdef double[::1] hist2 = self.hist2.reshape(-1)
        cdef int[::1] chead = self.chead
        cdef int[::1] cnext = self.cnext
        cdef int[::1] ccell = self.ccell
        cdef double[::1] cpk = self.cpk
        cdef int[::1] prow = self.prow
        cdef double[::1] pf = self.pf
        cdef double[::1] prs = self.prs
        cdef double[::1] pfs = self.pfs
        cdef double[::1] pov = self.pov
        cdef double[::1] pyt = self.pyt
        self.s.prow = &prow[0]
        self.s.pf = &pf[0]
        self.s.prs = &prs[0]
        self.s.pfs = &pfs[0]
        self.s.pov = &pov[0]
        self.s.pyt = &pyt[0]
        cdef double[::1] pfa = self.pfa
        cdef int[::1] ell = self.ell
        cdef int[::1] nin = self.nin
        cdef int[::1] ellt = self.ellt
        self.s.pfa = &pfa[0]
        self.s.ell = &ell[0] if self.pull else NULL
        self.s.ellt = &ellt[0] if self.pull and self.nthreads > 1 else NULL
        self.s.nin = &nin[0]
        cdef double[::1] fbuf = self.fbuf.reshape(-1)
        cdef double[::1] f4 = self.f4.reshape(-1)
        cdef double[::1] ftmp = self.ftmp
        self.s.pos = &pos[0, 0]
        cdef double[:, ::1] pos2
        if self.pos2 is not None:
            pos2 = self.pos2
            self.s.pos2 = &pos2[0, 0]
        else:
            self.s.pos2 = NULL
        self.s.vel = &vel[0, 0]
        self.s.vel2 = &vel2[0, 0]
        self.s.frc = &frc[0, 0]
        self.s.rad = &rad[0]
        self.s.invm = &invm[0]
        self.s.omg = &omg[0]
        self.s.omr = &omr[0]
        self.s.trq = &trq[0]
        self.s.invI = &invI[0]
        self.s.ref = &ref[0, 0]
        self.s.wpos = &wpos[0, 0]
        self.s.wrapk = &wrapk[0, 0]
        self.s.start = &start[0]
        self.s.nbr = &nbr[0]
        self.s.sh = &sh[0, 0]
        self.s.hist = &hist[0]
        self.s.start2 = &start2[0]
        self.s.nbr2 = &nbr2[0]
        self.s.sh2 = &sh2[0, 0]
        self.s.hist2 = &hist2[0]
        self.s.chead = &chead[0]
        self.s.ccap = self.chead.shape[0]
        self.s.cnext = &cnext[0]
        self.s.ccell = &ccell[0]
        self.s.cpk = &cpk[0]
        cdef int[::1] tstart = self.tstart
        cdef int[::1] tk = self.tk
        cdef int[::1] xk = self.xk
        cdef int[::1] xo = self.xo
        cdef int[::1] tfill = self.tfill
        cdef i8[:, ::1] bsh = self.bsh
        self.s.tstart = &tstart[0]
        self.s.tk = &tk[0]
        self.s.xk = &xk[0]
        self.s.xo = &xo[0]
        self.s.tfill = &tfill[0]
        self.s.bsh = &bsh[0, 0]
        self.s.fbuf = &fbuf[0]
        self.s.f4 = &f4[0]
        self.s.ftmp = &ftmp[0]

    cdef _grow(self):
        """Reallocate the list after OVERFLOW (history is rebuilt from the old rows)."""
        need = int(self.s.need)
        self._alloc_list(int(need * 1.3) + 64, True)
        self._sync()

    def reserve(self, long cap):
        """Resize the neighbour list to ``cap`` slots (>= the current pair count)."""
        if cap < self.s.npairs:
            raise ValueError(f"cap must be >= the current pair count {self.s.npairs}, "
                             f"got {cap}")
        self._alloc_list(cap, True)
        self._sync()

    @property
    def capacity(self):
        return self.s.cap

    @property
    def pull_slots(self):
        """The slot width of the pull form that this engine's one-thread frictionless
        force passes run with the current list (forming it if needed), or 0 where they
        keep the scatter (no pull arrays, a particle with too many slots, or
        :func:`pull_scatter` off)."""
        return self.s.ellw if _pull_ready(&self.s) else 0

    def build_now(self):
        """Rebuild the neighbour list now (reallocating as needed)."""
        cdef int st
        while True:
            with nogil:
                st = build(&self.s)
            if st == ST_OVERFLOW:
                self._grow()
                continue
            return

    cdef _load_history(self, pairs, springs):
        # map (i, j) on the minimum image to the list slot with the same image; the
        # loop runs in C (a frictional packing carries some 2 N springs: the former
        # Python loop cost 60 ms at N = 8192, more than a hundred MD steps)
        cdef const cnp.int64_t[:, ::1] pr = np.ascontiguousarray(pairs, dtype=np.int64)
        cdef const double[:, ::1] y = np.ascontiguousarray(springs, dtype=np.float64)
        cdef long m = pr.shape[0]
        if y.shape[0] != m or (m and (pr.shape[1] != 2 or y.shape[1] != 2)):
            raise ValueError(f"hist_pairs and hist_springs must be (K, 2) arrays of one K, "
                             f"got {np.shape(pairs)} and {np.shape(springs)}")
        if m and (np.min(pairs) < 0 or np.max(pairs) >= self.s.n):
            raise ValueError(f"hist_pairs must be particle ids in [0, {self.s.n}), got "
                             f"[{np.min(pairs)}, {np.max(pairs)}]")
        if m:
            with nogil:
                _match_springs(&self.s, &pr[0, 0], &y[0, 0], m)

    cdef _check_mode(self, int mode):
        if mode not in (0, 1, 2):
            raise ValueError(f"mode must be 0, 1 or 2, got {mode}")
        if mode == 2 and not self.s.frictional:
            raise ValueError("mode 2 (frictional law) needs an engine built with "
                             "frictional=True")

    def compute_forces(self, int mode, double dt=0.0):
        """Evaluate forces (and torques) at the current state with law ``mode``.

        ``dt`` advances the tangential springs (mode 2 only; 0 leaves them as they are).
        """
        self._check_mode(mode)
        with nogil:
            compute_forces(&self.s, mode, dt)

    def md(self, long nsteps, double dt, double gam, int mode, bint conv=False,
           double tol=0.0, double vtol=0.0):
        """Up to ``nsteps`` velocity-Verlet steps; returns (status, steps done).

        ``gam`` is the background damping rate; with ``conv`` the run stops (status
        CONVERGED) once every |F/m| < tol and |v| < vtol.  Forces must be valid for the
        current state on entry (call :meth:`compute_forces`).
        """
        cdef long done = 0
        cdef int st, resume = 0
        self._check_mode(mode)
        self._load_rates()
        while True:
            with nogil:
                st = run_md(&self.s, nsteps, dt, gam, mode, conv, tol, vtol, 0, 0.0,
                            1.0, 0.0, &done, resume)
            if st == ST_OVERFLOW:
                self._grow()
                resume = 1
                continue
            self._save_rates()
            return st, done

    def rescale_md(self, long nsteps, double dt, double gam, int mode, double tol,
                   double x_target, double lam, double rtol):
        """Up to ``nsteps`` steps of the radius-rescaling protocol; (status, steps done).

        After every velocity-Verlet step each radius is multiplied by
        1 + (x_target - x_m/d) / lam; ``x_target``, ``lam`` and ``tol`` are in units of
        the mean diameter d (:attr:`mean_diameter`, multiplied by the same factors).
        CONVERGED once every |F/m| < tol d and |x_m/d - x_target| < rtol x_target.
        """
        cdef long done = 0
        cdef int st, resume = 0
        self._check_mode(mode)
        self._load_rates()
        while True:
            with nogil:
                st = run_md(&self.s, nsteps, dt, gam, mode, 1, tol, 0.0, 1, x_target,
                            lam, rtol, &done, resume)
            if st == ST_OVERFLOW:
                self._grow()
                resume = 1
                continue
            self._save_rates()
            return st, done

    def fire(self, long until, double tol, params, state):
        """FIRE iterations until ``state.iteration`` reaches ``until``; (status, fields).

        ``params`` has the attributes dt_max, dt_min, f_inc, f_dec, alpha0, f_alpha,
        n_delay, n_neg_max; ``state`` dt, alpha, iteration, n_pos, n_neg, n_resets,
        dt_largest (e.g. :class:`granstoch.engine.core.FireState`).  ``fields`` is a dict
        of the new state (those names plus max_acceleration).
        """
        cdef int st, resume = 0
        cdef FireCtl f
        f.dt = state.dt
        f.alpha = state.alpha
        f.iteration = state.iteration
        f.n_pos = state.n_pos
        f.n_neg = state.n_neg
        f.n_resets = state.n_resets
        f.dt_largest = state.dt_largest
        f.max_acc = float("nan")
        f.dt_max = params.dt_max
        f.dt_min = params.dt_min
        f.f_inc = params.f_inc
        f.f_dec = params.f_dec
        f.alpha0 = params.alpha0
        f.f_alpha = params.f_alpha
        f.n_delay = params.n_delay
        f.n_neg_max = params.n_neg_max
        f.P = 0.0
        f.fn2 = 0.0
        f.sums_ok = 0
        self._load_rates()
        while True:
            with nogil:
                st = run_fire(&self.s, until, tol, &f, resume)
            if st == ST_OVERFLOW:
                self._grow()
                resume = 1
                continue
            break
        self._save_rates()
        return st, dict(dt=f.dt, alpha=f.alpha, iteration=f.iteration, n_pos=f.n_pos,
                        n_neg=f.n_neg, n_resets=f.n_resets, dt_largest=f.dt_largest,
                        max_acceleration=f.max_acc)

    def set_state(self, positions=None, velocities=None, omegas=None):
        """Copy new positions (N, 2), velocities (N, 2) or spins (N,) into the engine.

        Arrays are in the engine's order.  New positions rebuild the neighbour list when
        a particle moved more than the skin allows since the last build.  Forces are not
        re-evaluated: call :meth:`compute_forces` before running a kernel.
        """
        cdef double m2
        n = self.s.n
        for name, a, buf, shape in (("positions", positions, self.pos, (n, 2)),
                                    ("velocities", velocities, self.vel, (n, 2)),
                                    ("omegas", omegas, self.omg, (n,))):
            if a is None:
                continue
            if name == "omegas" and not self.s.frictional:
                raise ValueError("omegas need an engine built with frictional=True")
            a = np.asarray(a, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            buf[...] = a
        if positions is not None:
            d = self.pos - self.ref
            m2 = float(np.max(np.einsum("ij,ij->i", d, d))) if n else 0.0
            if not (m2 < 1e300) or need_rebuild(&self.s, m2):
                self.build_now()

    def _rate_key(self):
        return (int(self.nthreads), int(self.s.n).bit_length())

    def _load_rates(self):
        r = _RATES.get(self._rate_key())
        if r is not None and self.s.est1[0] == 0.0 and self.s.estT[0] == 0.0 \
                and self.s.est1[1] == 0.0 and self.s.estT[1] == 0.0:
            self.s.est1[0], self.s.est1[1], self.s.estT[0], self.s.estT[1] = r[:4]
            self.s.since[0], self.s.since[1] = r[4:6]
            self.s.measT[0], self.s.measT[1] = r[6:]

    def _save_rates(self):
        if self.nthreads > 1:
            _RATES[self._rate_key()] = (self.s.est1[0], self.s.est1[1], self.s.estT[0],
                                        self.s.estT[1], self.s.since[0], self.s.since[1],
                                        self.s.measT[0], self.s.measT[1])

    @property
    def thread_rates(self):
        """Measured ns per particle-step with one thread and with the team.

        Returns
        -------
        dict
            ``{"md": (one thread, team), "fire": (one thread, team)}``; 0 where not
            measured (always 0 with ``nthreads == 1``).
        """
        return {"md": (self.s.est1[0] * 1e9, self.s.estT[0] * 1e9),
                "fire": (self.s.est1[1] * 1e9, self.s.estT[1] * 1e9)}

    @property
    def thread_usage(self):
        """Steps (FIRE iterations) this engine ran with one thread and with the team.

        Returns
        -------
        dict
            ``{"md": (one thread, team), "fire": (one thread, team)}`` of the timed
            multi-threaded drivers, ``"build_s"``: seconds in neighbour-list builds,
            and ``"ranges"``: the boundaries of the team's particle ranges after its
            last MD or FIRE block (thread t owns the particles from entry t to entry
            t + 1 in the engine's spatial order; the team moves them to where its
            threads finish together, see gs_rebalance), an empty tuple before any.
        """
        return {"md": (int(self.s.steps1[0]), int(self.s.stepsT[0])),
                "fire": (int(self.s.steps1[1]), int(self.s.stepsT[1])),
                "build_s": float(self.s.tbuild),
                "ranges": tuple(int(self.s.split[u])
                                   for u in range(self.s.split_nt + 1)
                                   if self.s.split_nt > 0)}

    def list_arrays(self):
        """Copies of the neighbour list (internal ids; a diagnostic): dict of ``start``
        (N + 1,) row offsets, ``nbr`` (P,) partners j > i, ``sh`` (P, 2) image shifts of
        j (the force loops form the partner's image offset sh L [sigma_bar] from them),
        and the flat form of the force loops, ``prow`` (P,) rows."""
        m = int(self.s.npairs)
        return {"start": np.array(self.start), "nbr": np.array(self.nbr[:m]),
                "sh": np.array(self.sh[:m]), "prow": np.array(self.prow[:m])}

    def contact_pairs(self, double min_overlap=0.0):
        """(i, j) int64 arrays of listed pairs with overlap > min_overlap (internal ids)."""
        out_i = np.empty(max(1, self.s.npairs), dtype=np.intc)
        out_j = np.empty(max(1, self.s.npairs), dtype=np.intc)
        cdef int[::1] oi = out_i
        cdef int[::1] oj = out_j
        cdef long cnt
        with nogil:
            cnt = _listed_contacts(&self.s, min_overlap, &oi[0], &oj[0])
        return out_i[:cnt].astype(np.int64), out_j[:cnt].astype(np.int64)

    def max_norms(self):
        """(max_i |F_i| / m_i, max_i |v_i|) of the current state, in one pass.

        Frictional engines include R_i |T_i| / I_i and R_i |omega_i|.  Any NaN in the
        state gives (nan, nan), not a silently smaller maximum.
        """
        cdef double out[2]
        cdef int bad
        with nogil:
            bad = gs_max_norms(self.s.n, self.s.frc, self.s.vel, self.s.invm,
                               self.s.frictional, self.s.rad, self.s.trq, self.s.invI,
                               self.s.omg, out)
        if bad:
            return float("nan"), float("nan")
        return out[0], out[1]

    def all_finite(self):
        """True if positions, velocities and forces (frictional: also spins and
        torques) are all finite."""
        cdef long n = self.s.n
        cdef bint ok
        with nogil:
            ok = (gs_all_finite(2 * n, self.s.pos) and gs_all_finite(2 * n, self.s.vel)
                  and gs_all_finite(2 * n, self.s.frc))
            if ok and self.s.frictional:
                ok = gs_all_finite(n, self.s.omg) and gs_all_finite(n, self.s.trq)
        return bool(ok)

    def jammed(self, double min_overlap):
        """True if the contacts with overlap > ``min_overlap`` have a rigid backbone.

        The backbone is the 3-core of the contact graph: particles with fewer than 3
        such contacts (rattlers) are removed, each removal lowering its partners'
        counts, until none is left to remove (O(N + contacts) peeling, gs_rigid.h; the
        same set as repeated sweeps, since the 3-core is unique).
        """
        cdef long n = self.s.n, c, m = max(1, self.s.npairs)
        cdef int alive
        pairs_a = np.empty(3 * m, dtype=np.intc)
        work_a = np.empty(4 * n + 2, dtype=np.intc)
        flag_a = np.empty(n, dtype=np.int8)
        cdef int[::1] pairs = pairs_a, work = work_a
        cdef i8[::1] flag = flag_a
        with nogil:
            c = _listed_contacts(&self.s, min_overlap, &pairs[0], &pairs[m])
            alive = gs_rigid_core(n, c, &pairs[0], &pairs[m], &work[0], &work[n + 1],
                                  &pairs[2 * m], &work[2 * n + 2], &work[3 * n + 2],
                                  &flag[0])
        return bool(alive)

    def history(self):
        """(pairs (K, 2) int64 i < j, springs (K, 2)) of the slots with a non-zero spring.

        Pairs are reported with i < j of the list; if the same pair has two images (tiny
        boxes only) both are reported.
        """
        if not self.s.frictional:
            return None
        cnt = int(self.s.npairs)
        h = self.hist[:cnt]
        nz = np.flatnonzero((h[:, 0] != 0) | (h[:, 1] != 0))
        rows = np.repeat(np.arange(self.s.n), np.diff(self.start))
        pairs = np.stack([rows[nz], self.nbr[nz]], axis=1).astype(np.int64)
        return pairs, h[nz].copy()

    @property
    def n_builds(self):
        return self.s.nbuilds

    @property
    def n_pairs(self):
        return self.s.npairs

    @property
    def overlap_sum(self):
        _sums(&self.s)
        return self.s.ovsum

    @property
    def overlap2_sum(self):
        _sums(&self.s)
        return self.s.ov2sum

    @property
    def spring2_sum(self):
        _sums(&self.s)
        return self.s.ytsum

    @property
    def n_contacts(self):
        return self.s.ncont

    @property
    def mean_diameter(self):
        """Mean diameter tracked by the rescaling kernel (2 mean(R) at construction)."""
        return self.s.dmean

    @property
    def skin(self):
        return self.s.skin

    @property
    def frictional(self):
        return bool(self.s.frictional)

    @property
    def positions(self):
        """(N, 2) positions, read-only view (wrapped into [0, L) at every list build)."""
        return _readonly_view(self.pos)

    @property
    def velocities(self):
        """(N, 2) velocities, read-only view."""
        return _readonly_view(self.vel)

    @property
    def force(self):
        """(N, 2) contact forces of the last evaluation, read-only view."""
        return _readonly_view(self.frc)

    @property
    def torque(self):
        """(N,) torques of the last evaluation (None for frictionless engines)."""
        return _readonly_view(self.trq) if self.s.frictional else None

    @property
    def omegas(self):
        """(N,) angular velocities (None for frictionless engines)."""
        return _readonly_view(self.omg) if self.s.frictional else None

    @property
    def radii(self):
        """(N,) radii, read-only view (the rescaling kernel changes them)."""
        return _readonly_view(self.rad)

    @property
    def inv_mass(self):
        """(N,) 1 / m_i, read-only view."""
        return _readonly_view(self.invm)

    @property
    def inv_inertia(self):
        """(N,) 1 / I_i = 2 / (m_i R_i^2) (None for frictionless engines)."""
        return _readonly_view(self.invI) if self.s.frictional else None


# pid of the process whose OpenMP runtime started its thread pool (0: none yet).  GNU
# libgomp's pool does not survive fork(): a child that enters a parallel region after
# its parent used one waits forever (measured: a forked sweep worker hung on its first
# 2-thread region).  Such a child runs every engine on one thread instead -- the same
# bits, since results do not depend on the thread count.
_omp_pid = 0
_omp_warned = False


def _team_ok():
    """False in a forked child of a process that used OpenMP threads."""
    return _omp_pid == 0 or _omp_pid == os.getpid()


def _team_size(int nthreads):
    """``nthreads``, or 1 (with one RuntimeWarning per process) where a team cannot
    run (:func:`_team_ok`); marks this process as a user of OpenMP threads."""
    global _omp_pid, _omp_warned
    if nthreads <= 1 or not GS_HAVE_OPENMP:
        return 1 if nthreads <= 1 else nthreads
    if not _team_ok():
        if not _omp_warned:
            _omp_warned = True
            import warnings
            warnings.warn(f"this process was forked from one that had used OpenMP "
                          f"threads (pid {_omp_pid}): GNU OpenMP cannot start threads "
                          f"here, so the engine runs on one thread (the same results); "
                          f"use a 'forkserver' or 'spawn' multiprocessing context for "
                          f"threaded workers", RuntimeWarning, stacklevel=3)
        return 1
    _omp_pid = os.getpid()
    return nthreads


cdef extern from *:
    """
    #ifdef _OPENMP
    #define GS_HAVE_OPENMP 1
    #else
    #define GS_HAVE_OPENMP 0
    #endif
    """
    int GS_HAVE_OPENMP


def openmp_enabled():
    """True when the extension was compiled with OpenMP (a compile-time fact: asking
    starts no threads, so it is safe in a forked child)."""
    return bool(GS_HAVE_OPENMP)


def inverse_permutation(const cnp.int64_t[::1] perm):
    """``inv`` with ``inv[perm[k]] = k`` (``perm`` a permutation of 0..N-1, unchecked)."""
    cdef long n = perm.shape[0], k
    inv_a = np.empty(n, dtype=np.int64)
    cdef cnp.int64_t[::1] inv = inv_a
    with nogil:
        for k in range(n):
            inv[perm[k]] = k
    return inv_a


def cell_order(const double[:, ::1] pos, double box, long nc):
    """The permutation of :func:`granstoch.engine.core.spatial_order` in O(N) (a stable
    counting sort on the serpentine cell key; identical to a stable argsort).  The keys
    of particles inside the box are formed in one vector pass (gs_cell_keys)."""
    cdef long n = pos.shape[0]
    key_a = np.empty(max(n, 1), dtype=np.int64)
    cnt_a = np.zeros(nc * nc + 1, dtype=np.int64)
    perm_a = np.empty(n, dtype=np.int64)
    cdef long[::1] key = key_a
    cdef long[::1] cnt = cnt_a
    cdef long[::1] perm = perm_a
    if n == 0:
        return perm_a
    with nogil:
        gs_cell_order(n, &pos[0, 0], box, nc, &key[0], &cnt[0], &perm[0])
    return perm_a
