/* Multi-threaded blocks of steps for granstoch's engine (C, OpenMP).

   Included by _engine.pyx; calls the per-pair and per-particle kernels of
   engine_kernels.h (gs_pairs_nf, gs_kick_drift, ...) on sub-ranges.

   Design
   ------
   * One OpenMP parallel region per block of steps (md, FIRE) or per force evaluation;
     inside it the passes are work-shared by hand (static ranges) and separated by a
     spinning barrier of our own (gs_bar_wait: atomics, pause, then sched_yield), so a
     step costs one to five barriers (plain MD: pure springs one, damped two,
     frictional three; a frictional relaxation four, the radius-rescaling protocol
     five; one more on a step that builds the list) of
     well under a microsecond on idle cores and never a futex sleep: the libgomp wait
     policy only matters at region entry.  What a barrier costs in practice is the wait
     for the slowest thread, so every barrier saved counts (N = 8192, 2 threads: 8.2 ->
     6.5 ns per particle-step for the first one).
   * Contact law without springs (modes 0/1, MD and FIRE): every thread owns a range
     of particles and their rows of the half list, and computes their forces alone:
     the few pairs of earlier rows that end on its particles first, then its own rows
     with the one-thread blocked pair loop and scatter (gs_forces_own, below).  No
     per-pair buffer, no barrier between the pair loop and the particle passes.
   * Frictional law (mode 2: the springs of a pair are advanced once, by one thread):
     the same ranges, but a thread's pairs whose partner belongs to a later thread are
     evaluated first into per-pair buffers (springs put back), and after a barrier the
     receiving thread adds them before its own rows (gs_fr_outgoing, gs_fr_own).
   * Both add a particle's pair forces in the order of the serial scatter, so the
     forces are bit-for-bit those of the one-thread kernel, for any thread count.
   * FIRE's sums over particles use 8 fixed lanes (particle q in lane q % 8, one
     serial chain per lane, lanes added in a fixed tree): each thread writes the terms
     of its own (contiguous) particles to a scratch array and, after a barrier, every
     thread forms the same lane chains over the whole array, so the sums are the
     one-thread ones.  Maxima are exact in any order; contact counts are integers.
   * Hence every result of the engine is the same, bit for bit, for every thread count
     and for every split of the particles into ranges, so the MD and FIRE teams move
     their ranges while they run, to where the threads finish a step together (cores
     of a virtual machine whose speeds wander apart: gs_rebalance, below).
   * The neighbour-list build runs on the team too (gs_list_build, gs_build.h: each
     thread wraps and scans the rows of its own particles, the rows then copied after
     those of the threads before it, so the list is the serial one slot for slot).
     The serial pieces left inside a block are the build's transposed list (thread
     0, about a seventh of a team build at N = 131072) and, in the radius-rescaling
     preparation, the overlap sum in list order (thread 0).
*/
#ifndef GS_THREADS_H
#define GS_THREADS_H

#include <math.h>
#include <string.h>
#include <sched.h>
#include <time.h>
#include <unistd.h>
#include "engine_kernels.h"
#ifdef _OPENMP
#include <omp.h>
#endif

/* the largest team */
#define GS_MAXTHR 64

typedef struct gs_sys {
    long n;
    double L;
    double skin;
    double* pos;
    double* pos2;       /* the team's second position buffer (MD, mode 0) */
    double* vel;
    double* vel2;       /* FIRE's second velocity buffer (the kick formed ahead) */
    double* frc;
    double* rad;
    double* invm;
    double* omg;
    double* omr;
    double* trq;
    double* invI;
    double* ref;
    double* wpos;
    signed char* wrapk;
    int* start;
    int* nbr;
    signed char* sh;
    double* hist;
    int* start2;
    int* nbr2;
    signed char* sh2;
    double* hist2;
    int* prow;
    double* pf;
    double* prs;
    double* pfs;
    double* pov;
    double* pyt;
    /* the pull form of the one-thread frictionless force pass (engine_kernels.h,
       gs_pull_index): per-pair forces (2 cap + 2), the slots (n x GS_PULL_WMAX; NULL:
       this engine keeps the scatter), partner counts and a fill scratch (2 n), the
       slots' width; ell_state 0: to be formed (every build), 1 formed, -1 this list
       keeps the scatter */
    double* pfa;
    int* ell;
    int* nin;           /* 3 n: partner counts, fill scratch, the team's counts */
    int* ellt;          /* the team's slots (gs_pull_index_team; NULL: none) */
    int ellw;
    int ell_state;
    int* chead;
    int* cnext;
    int* ccell;
    double* cpk;
    int* tstart;        /* transposed list: pairs where particle p is the partner j ... */
    int* tk;            /* ... are tk[tstart[p] .. tstart[p + 1]), ascending pair index */
    int* xk;            /* incoming pairs of each thread's particles (gs_xin_update) */
    int* xo;            /* frictional team: each thread's outgoing pairs (gs_xin_update) */
    int* tfill;         /* scratch of the transposition (n ints) */
    signed char* bsh;   /* team builds: the image shifts of the rows of threads t > 0
                           (their partners and rows go to tk and xk, gs_list_build) */
    long ccap;
    long cap;
    long need;
    long npairs;
    int nthr;
    double* fbuf;
    double* ftmp;       /* (4 N) per-particle FIRE terms of the team blocks */
    double* f4;
    double kn;
    double etan;
    double kt;
    double etat;
    double mu;
    int frictional;
    double rmax_ref;
    double rmax_cur;
    double dmean;
    double ovsum;
    double ov2sum;
    double ytsum;
    long ncont;
    long nbuilds;
    int sums_dirty;
    int last_mode;
    /* thread-count choice (gs_pick): seconds per particle-step measured with one
       thread (est1) and with the team (estT), per kind of block (0: md, 1: FIRE), and
       blocks run since the slower of the two was last measured */
    double est1[2];
    double estT[2];
    long since[2];
    /* timed team chunks behind estT (gs_record; gs_pick trusts fewer than GS_TRUST
       little) */
    long measT[2];
    /* seconds spent in neighbour-list builds (serial in both choices, so a chunk's
       timing leaves them out), and steps run with one thread / with the team */
    double tbuild;
    long steps1[2];
    long stepsT[2];
    /* 1 while a timed one-thread chunk runs: its force passes stay on one thread (the
       standalone force evaluation shares the pair loop out when the team is faster,
       which would make the one-thread timing a hybrid of both) */
    int serial_only;
    /* the process that built this engine: GNU OpenMP cannot start a team in a forked
       child of a process that ran one, so another process runs it on one thread */
    long team_pid;
    /* the MD team's particle ranges, split[t] .. split[t + 1] for thread t of
       split_nt (0: not set, the equal split), carried from block to block
       (gs_rebalance) */
    long split[GS_MAXTHR + 1];
    int split_nt;
    /* the open window of gs_rebalance, carried from block to block (a chunk of the
       thread-count choice lasts about 16 ms: at N = 131072 fewer steps than a
       window): each thread's busy seconds and the steps counted */
    double bal_busy[GS_MAXTHR];
    long bal_steps;
    /* 1: the one-thread frictionless force passes leave the per-pair overlaps out (a
       step before the last of a block, see gs_overlaps_own) */
    int ov_skip;
} Sys;

/* 1 if this engine's team may run here (threads > 1, and this is its own process) */
static inline int gs_team_here(const Sys* s)
{
    return s->nthr > 1 && s->team_pid == (long)getpid();
}

/* FIRE 2.0 state, carried from block to block, and parameters */
typedef struct {
    double dt;              /* current FIRE time step */
    double alpha;           /* current mixing parameter */
    long iteration;         /* iterations done (one force evaluation each) */
    long n_pos;             /* consecutive iterations with P > 0 */
    long n_neg;             /* consecutive iterations with P <= 0 */
    long n_resets;          /* P <= 0 events so far */
    double dt_largest;      /* largest dt reached */
    double max_acc;         /* max |F/m| after the last iteration */
    double dt_max;
    double dt_min;
    double f_inc;
    double f_dec;
    double alpha0;
    double f_alpha;
    long n_delay;
    long n_neg_max;
    /* inside one adaptive call (gs_fire_adaptive): F.v and |F|^2 of the current forces
       and velocities as the last chunk left them (sums_ok 1), so that the next chunk
       does not form them again in a pass of its own (the same values, the same bits);
       0 everywhere else */
    double P;
    double fn2;
    int sums_ok;
} FireCtl;

/* run by thread 0 before a list build (the overlap sums of the old list) */
typedef int (*gs_build_fn)(Sys*);

/* ------------------------------------------------------------------ barrier */
/* pause iterations before a waiting thread starts to yield its core */
#define GS_SPIN 20000

typedef struct {
    int n;
    int count;
    int sense;
    char pad[64 - 3 * sizeof(int)];
} gs_bar;

static inline void gs_relax_cpu(void)
{
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

static inline void gs_bar_wait(gs_bar* b, int* lsense)
{
    int s = !*lsense;
    *lsense = s;
    if (__atomic_add_fetch(&b->count, 1, __ATOMIC_ACQ_REL) == b->n) {
        __atomic_store_n(&b->count, 0, __ATOMIC_RELAXED);
        __atomic_store_n(&b->sense, s, __ATOMIC_RELEASE);
    } else {
        long spins = 0;
        while (__atomic_load_n(&b->sense, __ATOMIC_ACQUIRE) != s) {
            if (spins < GS_SPIN) {
                spins++;
                gs_relax_cpu();
            } else {
                sched_yield();
            }
        }
    }
}

static inline double gs_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* a barrier whose waiting time is added to *waited */
static inline void gs_bar_timed(gs_bar* b, int* lsense, double* waited)
{
    double t0 = gs_now();
    gs_bar_wait(b, lsense);
    *waited += gs_now() - t0;
}

/* a thread that waited at the barriers of a step more than it worked, and more than
   GS_SLOW_S, flags the step: the team's threads do not all get a core (a busy
   machine), and a timed block (bail = 1) ends its chunk there */
#define GS_SLOW_S 5e-5
static inline double gs_slow(double waited, double t_step)
{
    return (waited > GS_SLOW_S && waited > 0.5 * (gs_now() - t_step)) ? 1.0 : 0.0;
}

/* per-thread slots of partial results, 64 bytes each; not aligned to cache lines (on
   the calling thread's stack two threads' slots may share one): aligning them, the
   barrier and FIRE's lane sums measured no gain on the AMD EPYC Zen 4 guest (fixed
   team at N = 8192, 16 alternating process pairs: 1 / 2 threads median 1.50x aligned
   against 1.59x as here, within the host's spread) */
typedef struct { double v[8]; } gs_slot;

static inline int gs_tid(void)
{
#ifdef _OPENMP
    return omp_get_thread_num();
#else
    return 0;
#endif
}

static inline int gs_nteam(void)
{
#ifdef _OPENMP
    return omp_get_num_threads();
#else
    return 1;
#endif
}

/* ------------------------------------------------------- transposed list */
/* tstart / tk: for every particle p the pairs k with nbr[k] == p, ascending k (a
   stable counting sort of the pair indices by partner) */
static void gs_transpose(long n, long m, const int* restrict nbr, int* restrict tstart,
                         int* restrict tk, int* restrict fill)
{
    long p, k;
    memset(tstart, 0, (n + 1) * sizeof(int));
    for (k = 0; k < m; k++)
        tstart[nbr[k] + 1]++;
    for (p = 0; p < n; p++)
        tstart[p + 1] += tstart[p];
    memcpy(fill, tstart, n * sizeof(int));
    for (k = 0; k < m; k++)
        tk[fill[nbr[k]]++] = (int)k;
}

/* ------------------------------------------ frictionless forces by particle range
   The contact-law modes 0/1 (no spring history) need no per-pair buffer: thread t
   owns particles p0..p1-1 and the rows of the half list that start there (pairs
   start[p0] .. start[p1]); a partner is never an earlier row (the list holds j > i
   only, images included).  The thread
     1. zeroes its particles' forces,
     2. adds the pairs of earlier rows whose partner is one of its particles ("incoming",
        a few near the range's first cell row and, through the periodic wrap, its
        last), recomputed here from positions and velocities, which nobody writes
        during the pass,
     3. runs the one-thread blocked pair loop and scatter over its own rows, leaving
        out the partner's share where the partner belongs to a later thread (that
        thread adds it as incoming).
   Per particle that is the serial order: first the pairs of rows before p0 (every
   incoming pair, ascending pair index), then its own range's rows in list order; so
   the forces are bit for bit the serial ones, with no barrier between the pair loop
   and the particle passes, and the pair loop streams through L1 as on one thread. */

/* one slot of gs_pairs_nf, scalar: the same operations in the same order (no FMA
   contraction; sqrt and division correctly rounded), so the bits of its SIMD lanes */
static inline void gs_pair_nf1(const Sys* s, const double* pos, long k, int damped,
                               double* restrict f)
{
    const double* vel = s->vel;
    int i = s->prow[k], j = s->nbr[k];
    double dx = pos[2 * j] + s->sh[2 * k] * s->L - pos[2 * i];
    double dy = pos[2 * j + 1] + s->sh[2 * k + 1] * s->L - pos[2 * i + 1];
    double d2 = dx * dx + dy * dy;
    double rs = s->prs[k];
    double d = sqrt(d2);
    double invd = 1.0 / d;
    double ov = rs - d;
    double fn = s->kn * ov;
    if (damped)
        fn = fn - s->etan * ((vel[2 * j] - vel[2 * i]) * dx
                             + (vel[2 * j + 1] - vel[2 * i + 1]) * dy) * invd;
    fn = fn * invd;
    int c = d2 < rs * rs;
    f[0] = c ? fn * dx : 0.0;
    f[1] = c ? fn * dy : 0.0;
}

/* a thread's incoming pairs, recollected after every list build */
typedef struct {
    long build;     /* s->nbuilds + 1 when collected (0: never) */
    long base;      /* they sit in xk[base .. base + n) */
    long n;
    long nout;      /* frictional: outgoing pairs, xo[start[p0] .. + nout) */
    long pbuild;    /* s->nbuilds + 1 when the pull slots were formed (0: never) */
    int pw;         /* their width (0: this thread keeps the scatter) */
} gs_xin;

/* incoming pairs of particles p0..p1-1: for each particle (ascending) the pairs
   before row p0 where it is the partner, ascending (they lead its transposed list);
   stored in the part of xk that mirrors the thread's part of tk (room enough) */
static void gs_xin_update(const Sys* s, long p0, long p1, gs_xin* x)
{
    long p, a, c = 0, k0 = s->start[p0], base = s->tstart[p0];
    if (x->build == s->nbuilds + 1)
        return;
    for (p = p0; p < p1; p++)
        for (a = s->tstart[p]; a < s->tstart[p + 1] && s->tk[a] < k0; a++)
            s->xk[base + c++] = s->tk[a];
    x->build = s->nbuilds + 1;
    x->base = base;
    x->n = c;
    x->nout = 0;
    if (s->frictional) {
        /* this thread's pairs whose partner belongs to a later thread */
        long k, k1 = s->start[p1];
        for (k = k0; k < k1; k++)
            if (s->nbr[k] >= p1)
                s->xo[k0 + x->nout++] = (int)k;
    }
}

/* The pull form (engine_kernels.h, gs_forces_nf_pull) for a thread of a team: its
   particles p0..p1-1 get their incoming pairs (rows before p0) added first, as in the
   scatter form, and then pull the rest: their partner pairs from this thread's rows
   (ascending pair index) and their own rows'.  So the slots of particle p are those of
   the one-thread form without the pairs of rows before p0, at ellt[p0 WMAX + (p - p0)
   w], partner counts at nin[2 n + p]; formed from the transposed list after each
   build, by each thread for its own particles.  Returns the width w, 0 where a
   particle has more than wmax slots (this thread keeps the scatter). */
static int gs_pull_index_team(const Sys* s, long p0, long p1, int wmax)
{
    long p, a, k, k0 = s->start[p0], m = s->npairs;
    int w = 0;
    int* e0 = s->ellt + p0 * (long)wmax;
    int* cin = s->nin + 2 * s->n;
    for (p = p0; p < p1; p++) {
        int c = 0, t;
        for (a = s->tstart[p]; a < s->tstart[p + 1]; a++)
            c += s->tk[a] >= k0;
        cin[p] = c;
        t = c + (s->start[p + 1] - s->start[p]);
        w = t > w ? t : w;
    }
    if (w == 0 || w > wmax)
        return 0;
    for (p = p0; p < p1; p++) {
        int* e = e0 + (p - p0) * w;
        int c = 0;
        for (a = s->tstart[p]; a < s->tstart[p + 1]; a++)
            if (s->tk[a] >= k0)
                e[c++] = 2 * s->tk[a];
        for (k = s->start[p]; k < s->start[p + 1]; k++)
            e[c++] = (int)(2 * k);
        while (c < w)
            e[c++] = (int)(2 * m);
    }
    return w;
}

/* forces of modes 0/1 on particles p0..p1-1 into s->frc (steps 1-3 above); pair
   loop over this thread's rows; returns its contacts.  ``clean``: this thread's part
   of s->frc is zero already (its fused kick or FIRE move left it so) */
static double gs_forces_own(Sys* s, const double* pos, int damped, long p0, long p1,
                            gs_xin* x, int clean, int keep_ov)
{
    double buf[2 * GS_BLK], f[2], nco = 0.0;
    double* fb = s->frc;
    long a, k, kb, k1 = s->start[p1];
    gs_xin_update(s, p0, p1, x);
    if (s->ellt && gs_pull_on && x->pbuild != s->nbuilds + 1) {
        x->pw = gs_pull_index_team(s, p0, p1, GS_PULL_WMAX);
        x->pbuild = s->nbuilds + 1;
    }
    if (!clean)
        memset(fb + 2 * p0, 0, 2 * (p1 - p0) * sizeof(double));
    for (a = x->base; a < x->base + x->n; a++) {
        long q = s->xk[a];
        int j = s->nbr[q];
        gs_pair_nf1(s, pos, q, damped, f);
        fb[2 * j] += f[0];
        fb[2 * j + 1] += f[1];
    }
    if (s->ellt && gs_pull_on && x->pw > 0) {
        const int* e0 = s->ellt + p0 * (long)GS_PULL_WMAX - p0 * (long)x->pw;
        const int* cin = s->nin + 2 * s->n;
        long done = p0, upto;
        for (k = s->start[p0]; k < k1; k = kb) {
            kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
            nco += gs_pairs_nf(k, kb, pos, s->vel, s->prs, s->prow, s->nbr, s->sh,
                               s->L, s->kn, s->etan, damped, s->pfa + 2 * k,
                               keep_ov ? s->pov + k : NULL);
            upto = kb < k1 ? s->prow[kb] : p1;
            if (upto > done) {
                gs_pull(done, upto, e0, cin, x->pw, s->pfa, fb);
                done = upto;
            }
        }
        if (done < p1)
            gs_pull(done, p1, e0, cin, x->pw, s->pfa, fb);
        return nco;
    }
    for (k = s->start[p0]; k < k1; k = kb) {
        kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
        nco += gs_pairs_nf(k, kb, pos, s->vel, s->prs, s->prow, s->nbr, s->sh,
                           s->L, s->kn, s->etan, damped, buf,
                           keep_ov ? s->pov + k : NULL);
        gs_scatter(k, kb, s->prow, s->nbr, buf, fb, p1);
    }
    return nco;
}

/* The per-pair overlaps are read only by the overlap sums (energies, the jamming and
   rescaling protocols), of the last force evaluation.  So the plain MD and FIRE blocks
   (the team's here, the one-thread ones in _engine.pyx) write them (s->pov, 8 bytes a
   pair, about a tenth of the traffic of an MD step at large N) only in the force pass
   of the last step they plan; a block that ends earlier (converged, or a chunk cut
   short) takes them here, each thread for its rows, from the positions of that last
   force pass, with the pair loop's own arithmetic: the same bits as if every pass had
   written them.  gs_ov_writes: 1 as
   described, 0 every pass writes them, 2 (tests) no planned pass does, every block
   takes them at its end. */
static int gs_ov_writes = 1;
static void gs_overlaps_own(Sys* s, const double* pos, long p0, long p1)
{
    double buf[2 * GS_BLK];
    long k, kb, k1 = s->start[p1];
    for (k = s->start[p0]; k < k1; k = kb) {
        kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
        gs_pairs_nf(k, kb, pos, s->vel, s->prs, s->prow, s->nbr, s->sh, s->L, s->kn,
                    s->etan, 0, buf, s->pov + k);
    }
}

/* The frictional law by particle range: a pair's springs are advanced once per step,
   so a receiving thread cannot recompute the pairs of other threads' rows.  Instead:
     A. every thread evaluates its outgoing pairs (partner in a later thread's range)
        into the per-pair buffers pf / pfs, and puts their springs back as they were;
     -- barrier --
     B. every thread zeroes its particles' accumulators and adds its incoming pairs
        from pf / pfs (for each particle ascending pair index, as the serial scatter);
     C. then runs the one-thread blocked pair loop and scatter over its own rows (the
        outgoing pairs again, from the same springs: the same forces and the same new
        springs), leaving out the partners of later threads; forces and torques of its
        particles are unpacked from the accumulators here (a force evaluation alone)
        or by the MD step's fused second half (gs_unpack_kick2_fr).
   The serial order per particle, so the one-thread bits. */
#define GS_XO_CH 128
static void gs_fr_outgoing(Sys* s, double dt, long p0, long p1, gs_xin* x)
{
    /* the outgoing pairs, GS_XO_CH at a time, gathered into a small contiguous list
       (rows, partners, images, R_i + R_j and a copy of the springs) for the pair
       loop, whose vector form then runs four of them at a time (one call per pair
       ran the scalar tail loop: 4 % of the team's frictional MD at N = 8192); the
       springs advance in the copy only, and the forces go to pf / pfs at the pairs'
       own slots.  Per pair the same arithmetic, so the same bits. */
    int row[GS_XO_CH], nbr[GS_XO_CH];
    signed char sh[2 * GS_XO_CH];
    double L = s->L, prs[GS_XO_CH], hist[2 * GS_XO_CH];
    double pf[2 * GS_XO_CH], pfs[GS_XO_CH], pov[GS_XO_CH], pyt[GS_XO_CH];
    long a, c, m, k0;
    gs_xin_update(s, p0, p1, x);
    k0 = s->start[p0];
    for (a = 0; a < x->nout; a += m) {
        m = x->nout - a < GS_XO_CH ? x->nout - a : GS_XO_CH;
        for (c = 0; c < m; c++) {
            long k = s->xo[k0 + a + c];
            row[c] = s->prow[k];
            nbr[c] = s->nbr[k];
            sh[2 * c] = s->sh[2 * k];
            sh[2 * c + 1] = s->sh[2 * k + 1];
            prs[c] = s->prs[k];
            hist[2 * c] = s->hist[2 * k];
            hist[2 * c + 1] = s->hist[2 * k + 1];
        }
        gs_pairs_fr(0, m, s->pos, s->vel, s->omr, prs, row, nbr, sh, L, s->kn, s->etan,
                    s->kt, s->etat, s->mu, dt, hist, pf, pfs, pov, pyt);
        for (c = 0; c < m; c++) {
            long k = s->xo[k0 + a + c];
            s->pf[2 * k] = pf[2 * c];
            s->pf[2 * k + 1] = pf[2 * c + 1];
            s->pfs[k] = pfs[c];
        }
    }
}

/* steps B and C; returns this thread's contacts.  clean: this thread's accumulators
   are zero already (the MD step's fused second half left them so); unpack: forces and
   torques into frc and trq here (else the caller's gs_unpack_kick2_fr does it) */
static double gs_fr_own(Sys* s, double dt, long p0, long p1, const gs_xin* x, int clean,
                        int unpack)
{
    double buf[2 * GS_BLK], bufs[GS_BLK], nco = 0.0;
    double* f4 = s->f4;
    long a, k, kb, k1 = s->start[p1];
    if (!clean)
        memset(f4 + 4 * p0, 0, 4 * (p1 - p0) * sizeof(double));
    for (a = x->base; a < x->base + x->n; a++) {
        long q = s->xk[a];
        long j = s->nbr[q];
        f4[4 * j] += s->pf[2 * q];
        f4[4 * j + 1] += s->pf[2 * q + 1];
        f4[4 * j + 2] += s->pfs[q];
    }
    for (k = s->start[p0]; k < k1; k = kb) {
        kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
        nco += gs_pairs_fr(k, kb, s->pos, s->vel, s->omr, s->prs, s->prow, s->nbr,
                           s->sh, s->L, s->kn, s->etan, s->kt, s->etat, s->mu, dt,
                           s->hist, buf, bufs, s->pov, s->pyt);
        gs_scatter_fr(k, kb, s->prow, s->nbr, buf, bufs, f4, p1);
    }
    if (unpack)
        gs_unpack_fr(p1 - p0, f4 + 4 * p0, s->rad + p0, s->frc + 2 * p0, s->trq + p0);
    return nco;
}

static inline double gs_need_lim(const Sys* s)
{
    double g = s->rmax_cur - s->rmax_ref;
    return 0.5 * s->skin - (g > 0.0 ? g : 0.0);
}

/* a rebuild is due once a particle moved beyond lim since the last build (m2: the
   largest squared displacement) */
static inline int gs_rebuild_past(double lim, double m2)
{
    if (lim <= 0.0)
        return 1;
    return m2 > lim * lim;
}

static inline int gs_need_rebuild(const Sys* s, double m2)
{
    return gs_rebuild_past(gs_need_lim(s), m2);
}

#define GS_ST_OK 0
#define GS_ST_CONVERGED 1
#define GS_ST_NONFINITE 4

/* what the threads of a list build share (gs_list_build in gs_build.h) */
typedef struct {
    double rmax[GS_MAXTHR];     /* largest radius of each thread's particles */
    long p0[GS_MAXTHR];         /* each thread's first particle */
    long cnt[GS_MAXTHR];        /* pairs of each thread's rows */
    long ccnt[GS_MAXTHR];       /* particles in each thread's cells (gs_cell_sort) */
} gs_bshare;

/* the neighbour-list build, thread t of nt over particles p0..p1-1 (gs_build.h) */
static int gs_list_build(Sys* s, double* pos, int t, int nt, long p0, long p1,
                         gs_bar* bar, int* ls, gs_bshare* bs);

/* state shared by the team of one call */
typedef struct {
    gs_bar bar;
    gs_bshare bs;   /* of a build inside the call */
    /* two sets: the MD block alternates them by step (gs_step_slots) */
    gs_slot slot[2 * GS_MAXTHR];
    int st;         /* status of a build, broadcast to the team */
    int bflag;      /* rescaling MD: thread 0's decision to build */
    int out_st;     /* status of the call (thread 0) */
    long done;
    double lanes[4][8];     /* FIRE's lane sums, each lane from its thread */
} gs_team;

/* a list build by the team of a block, of the positions pos: thread 0 runs pre (the
   old list's overlap sums) first; every thread returns thread 0's status after a
   barrier, past which the new list is everyone's */
static inline int gs_team_build(Sys* s, double* pos, int t, int nt, long p0, long p1,
                                gs_team* tm, int* ls, gs_build_fn pre)
{
    int r;
    if (t == 0)
        pre(s);
    r = gs_list_build(s, pos, t, nt, p0, p1, &tm->bar, ls, &tm->bs);
    if (t == 0)
        tm->st = r;
    gs_bar_wait(&tm->bar, ls);
    return tm->st;
}

static inline double gs_max_at(const gs_slot* sl, int nt, int j)
{
    double m = sl[0].v[j];
    int u;
    for (u = 1; u < nt; u++)
        m = sl[u].v[j] > m ? sl[u].v[j] : m;
    return m;
}

static inline double gs_sum_at(const gs_slot* sl, int nt, int j)
{
    double a = sl[0].v[j];
    int u;
    for (u = 1; u < nt; u++)
        a += sl[u].v[j];
    return a;
}

static inline double gs_max_slots(const gs_team* tm, int nt, int j)
{
    return gs_max_at(tm->slot, nt, j);
}

static inline double gs_sum_slots(const gs_team* tm, int nt, int j)
{
    return gs_sum_at(tm->slot, nt, j);
}

/* the slots of MD step ``step``: the sets alternate, so a thread that runs ahead into
   the next step (no barrier between a force pass and the fused drift) never writes a
   slot that a slower one is still reading */
static inline gs_slot* gs_step_slots(gs_team* tm, long step)
{
    return tm->slot + (step & 1) * GS_MAXTHR;
}

/* ------------------------------------------------------- moving ranges
   Every result is the same for any split of the particles into the threads' ranges
   (a particle's pair forces are added in list order whoever owns it; the lane sums
   do not depend on the ranges), so the MD and FIRE teams move their ranges to where
   the threads finish together: on a virtual machine the two cores' speeds were
   measured to wander apart, independently, by up to 1.8x for a quarter of a second at
   a time, and with equal ranges the faster thread then waits at every barrier.  Each
   thread adds up its busy time (a step's time less its barrier waits; steps with a
   list build left out) over GS_BAL_W steps (the open window is kept in Sys from block
   to block, one split for both kinds of block); at the window's end every thread reads all of them from
   the slots and computes the same new boundaries: shares in proportion to the
   threads' speeds (particles per busy second), half way from the current ones, on
   multiples of 8 particles (no cache line of the (N, 2) arrays shared), each range at
   least N / (4 nt).  Imbalances below GS_BAL_TOL are left alone. */
#define GS_BAL_W 16
#define GS_BAL_TOL 1.04

/* 0: the equal split always (set_range_policy, for side-by-side benchmarks) */
static int gs_bal_on = 1;

static void gs_split_start(const Sys* s, int nt, long* b)
{
    int u;
    if (gs_bal_on && s->split_nt == nt && s->split[nt] == s->n) {
        for (u = 0; u <= nt; u++)
            b[u] = s->split[u];
    } else {
        for (u = 0; u <= nt; u++)
            b[u] = s->n * u / nt;
    }
}

/* tests only: every window moves the boundaries to skewed places (any particle, not
   only multiples of 8) drawn from the current ones, the same on every thread,
   whatever the timings say */
static int gs_bal_shuffle = 0;

static int gs_shuffle_ranges(long n, int nt, long* b, long lo)
{
    long room = n - (long)nt * lo, prev = 0;
    int u;
    if (room < 1)
        return 0;
    for (u = 1; u < nt; u++) {
        /* any particle, odd ones too (the passes' vector tails) */
        unsigned long h = (unsigned long)b[u] * 2654435761UL + 40503UL * (unsigned long)u;
        long q = lo + (long)((h >> 7) % (unsigned long)(room + 1));
        if (q < prev + lo)
            q = prev + lo;
        if (q > n - (long)(nt - u) * lo)
            q = n - (long)(nt - u) * lo;
        b[u] = q;
        prev = q;
    }
    return 1;
}

/* new boundaries b[1 .. nt-1] from the busy seconds sl[u].v[5] of ranges b[u] ..
   b[u + 1]; 1 if one moved */
static int gs_rebalance(long n, int nt, long* b, const gs_slot* sl)
{
    double v[GS_MAXTHR], vs = 0.0, wmin = 1e300, wmax = 0.0, acc = 0.0;
    long nb[GS_MAXTHR + 1], lo = n / (4 * nt);
    int u, moved = 0;
    if (!gs_bal_on || nt < 2 || n < 64L * nt)
        return 0;
    if (gs_bal_shuffle)
        return gs_shuffle_ranges(n, nt, b, lo);
    for (u = 0; u < nt; u++) {
        double w = sl[u].v[5];
        if (!(w > 0.0) || b[u + 1] <= b[u])
            return 0;
        v[u] = (double)(b[u + 1] - b[u]) / w;
        vs += v[u];
        wmin = w < wmin ? w : wmin;
        wmax = w > wmax ? w : wmax;
    }
    if (!(wmax < 1e300) || wmax < GS_BAL_TOL * wmin)
        return 0;
    nb[0] = 0;
    nb[nt] = n;
    for (u = 0; u + 1 < nt; u++) {
        double target, x;
        long q, hi = n - (long)(nt - 1 - u) * lo;
        acc += v[u] / vs;
        target = (double)n * acc;
        x = (double)b[u + 1] + 0.5 * (target - (double)b[u + 1]);
        q = ((long)(x + 4.0) / 8) * 8;
        if (q < nb[u] + lo)
            q = nb[u] + lo;
        if (q > hi)
            q = hi;
        nb[u + 1] = q;
    }
    for (u = 1; u < nt; u++) {
        moved |= nb[u] != b[u];
        b[u] = nb[u];
    }
    return moved;
}

/* ---------------------------------------------------------- forces alone */
void gs_forces_par(Sys* s, int mode, double dt)
{
    gs_team tm;
    memset(&tm, 0, sizeof tm);
    #pragma omp parallel num_threads(s->nthr)
    {
        int t = gs_tid(), nt = gs_nteam(), ls = 0;
        long n = s->n, p0 = n * t / nt, p1 = n * (t + 1) / nt;
        __atomic_store_n(&tm.bar.n, nt, __ATOMIC_RELAXED);
        if (mode == 2)
            gs_times(p1 - p0, s->omg + p0, s->rad + p0, s->omr + p0);
        else if (s->frictional)
            memset(s->trq + p0, 0, (p1 - p0) * sizeof(double));
        gs_bar_wait(&tm.bar, &ls);
        if (mode == 2) {
            gs_xin x = {0, 0, 0, 0, 0, 0};
            gs_fr_outgoing(s, dt, p0, p1, &x);
            gs_bar_wait(&tm.bar, &ls);
            tm.slot[t].v[0] = gs_fr_own(s, dt, p0, p1, &x, 0, 1);
        } else {
            gs_xin x = {0, 0, 0, 0, 0, 0};
            tm.slot[t].v[0] = gs_forces_own(s, s->pos, mode == 1, p0, p1, &x, 0, 1);
        }
        gs_bar_wait(&tm.bar, &ls);   /* every slot written before thread 0 sums */
        if (t == 0)
            s->ncont = (long)gs_sum_slots(&tm, nt, 0);
    }
    s->last_mode = mode;
    s->sums_dirty = 1;
}

/* overlap sums of the last force evaluation, in list order (as _pair_sums) */
static void gs_pair_sums(Sys* s, int mode)
{
    long k, m = s->npairs;
    double ovs = 0.0, ov2 = 0.0, yts = 0.0, ov;
    for (k = 0; k < m; k++) {
        ov = s->pov[k];
        ovs += ov;
        ov2 += ov * ov;
    }
    if (mode == 2)
        for (k = 0; k < m; k++)
            yts += s->pyt[k];
    s->ovsum = ovs;
    s->ov2sum = ov2;
    s->ytsum = yts;
    s->sums_dirty = 0;
}

/* ------------------------------------------------------------------- MD */
/* md_block of _engine.pyx with the team: same arguments, same results */
int gs_md_block_par(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                    double tol, double vtol, int prep, double xt, double lam, double rtol,
                    long* done, int resume, gs_build_fn pre, int bail)
{
    gs_team tm;
    double lim0 = gs_need_lim(s);   /* read before any thread can build */
    memset(&tm, 0, sizeof tm);
    tm.done = *done;
    #pragma omp parallel num_threads(s->nthr)
    {
        double lim = lim0;
        int t = gs_tid(), nt = gs_nteam(), ls = 0, st = GS_ST_OK, res = resume;
        int ov_ok = 1;      /* this thread's last force pass wrote the overlaps */
        int fr = (mode == 2);
        long b[GS_MAXTHR + 1];
        gs_split_start(s, nt, b);
        long n = s->n, p0 = b[t], p1 = b[t + 1], np = p1 - p0, dn = *done;
        /* busy seconds and steps of the open window (see gs_rebalance) */
        double busy = s->bal_busy[t], t_prev = 0.0, waited = 0.0;
        long wsteps = s->bal_steps;
        int built = 0;
        long k0 = 0, k1 = 0, i;
        double nco_prep = 0.0;
        int slow_end = 0;
        double h = 0.5 * dt, c2 = 1.0 / (1.0 + h * gam), tol2 = tol * tol;
        double vtol2 = vtol * vtol, dmean = s->dmean, m2, am2, vm2, mx[2], m2n = 0.0;
        /* plain frictionless MD (no test between steps): the second half kick of a step
           and the first half of the next in one pass (gs_kick2_drift, the bits of the
           two passes); the step's end-of-step barrier is then the next step's first */
        int fuse = !conv && !prep && !fr, drifted = 0, stop_next = 0, fz, clean = 0;
        /* plain frictional MD: a step's end needs no barrier of its own (its tests,
           slots 1-4, are read after the next step's first barrier, as for the fused
           pass); only the last step of the block, and a test, wait at its end.  A step
           that went non-finite is thus reported after the next kick and drift (the
           same step count as one thread; the NaN state itself differs, and no packing
           is made of it) */
        int pending = 0;
        int fclean = 0;     /* this thread's frictional accumulators are zero */
        /* plain pure-spring MD with two position buffers: the fused pass drifts from
           pc into pn while the others' force passes may still read pc, then the two
           swap (every thread keeps the same pair); s->pos is the engine's buffer,
           which holds the positions again when the block ends */
        int dbl = fuse && mode == 0 && s->pos2 != 0;
        double *pc = s->pos, *pn = s->pos2, *pown = s->pos;
        gs_xin xin = {0, 0, 0, 0, 0, 0};
        __atomic_store_n(&tm.bar.n, nt, __ATOMIC_RELAXED);
        while (dn < nsteps) {
            double t_step = gs_now();
            int win;
            if (t_prev > 0.0 && !built)
                busy += t_step - t_prev - waited;
            wsteps += t_prev > 0.0;
            win = wsteps >= GS_BAL_W;
            t_prev = t_step;
            built = 0;
            waited = 0.0;
            m2 = 0.0;
            if (drifted) {
                m2 = m2n;
            } else if (!res && fr) {
                /* kick, drift, spin kick and omega R in one pass (the bits of
                   gs_kick_drift, gs_spin_kick and gs_times) */
                m2 = gs_kick_drift_fr(np, h, dt, gam, s->vel + 2 * p0, s->frc + 2 * p0,
                                      s->invm + p0, pc + 2 * p0, s->ref + 2 * p0,
                                      s->omg + p0, s->trq + p0, s->invI + p0,
                                      s->rad + p0, s->omr + p0);
            } else if (!res) {
                m2 = gs_kick_drift(np, h, dt, gam, s->vel + 2 * p0, s->frc + 2 * p0,
                                   s->invm + p0, pc + 2 * p0, s->ref + 2 * p0);
            }
            if (fr && res)
                gs_times(np, s->omg + p0, s->rad + p0, s->omr + p0);
            else if (!fr && s->frictional && dn == *done)
                memset(s->trq + p0, 0, np * sizeof(double));
            gs_step_slots(&tm, dn)[t].v[0] = m2;
            if (win)
                gs_step_slots(&tm, dn)[t].v[5] = busy;
            gs_bar_timed(&tm.bar, &ls, &waited);
            m2 = gs_max_at(gs_step_slots(&tm, dn), nt, 0);
            if (win) {
                /* every pass before this barrier ran on the old ranges, every pass
                   after it runs on the new ones */
                if (gs_rebalance(n, nt, b, gs_step_slots(&tm, dn))) {
                    p0 = b[t];
                    p1 = b[t + 1];
                    np = p1 - p0;
                    xin.build = 0;      /* its incoming (and outgoing) pairs again */
                    xin.pbuild = 0;     /* and its pull slots */
                    /* the fused passes of every thread left every force (and
                       frictional accumulator) zero, so the flags could stay; cleared
                       so that no future path relies on that */
                    clean = 0;
                    fclean = 0;
                }
                busy = 0.0;
                wsteps = 0;
            }
            if (drifted || pending) {
                const gs_slot* pv = gs_step_slots(&tm, dn - 1);
                /* the end of the step the fused pass (or the frictional kick) finished
                   (slots 1-4 of that pass) */
                drifted = 0;
                pending = 0;
                am2 = gs_max_at(pv, nt, 2);
                vm2 = gs_max_at(pv, nt, 3);
                if (t == 0) {
                    s->ncont = (long)gs_sum_at(pv, nt, 1);
                    s->last_mode = mode;
                    s->sums_dirty = 1;
                }
                if (!(am2 < 1e300 && vm2 < 1e300)) {
                    st = GS_ST_NONFINITE;
                    break;
                }
                /* a slow step: end the chunk after this one (its drift is done) */
                stop_next = bail && gs_max_at(pv, nt, 4) > 0.0;
            }
            if (prep) {
                /* the rebuild test on thread 0 alone, broadcast through tm.st (the
                   radii, hence the limit, change every step: each thread rescales its
                   radii and thread 0 the largest radius rmax_cur, which the limit
                   reads, after the step's last barrier) */
                if (t == 0)
                    tm.bflag = res || gs_need_rebuild(s, m2);
                gs_bar_wait(&tm.bar, &ls);
                if (tm.bflag) {
                    st = gs_team_build(s, s->pos, t, nt, p0, p1, &tm, &ls, pre);
                    built = 1;
                    if (st != GS_ST_OK)
                        break;
                }
            } else if (res || gs_rebuild_past(lim, m2)) {
                /* every thread takes the same decision from the same m2 and its own
                   copy of the limit (as FIRE's team): the team waits for thread 0 only
                   on the steps that build a list, one barrier per step fewer */
                /* the build wraps the current positions in place */
                st = gs_team_build(s, pc, t, nt, p0, p1, &tm, &ls, pre);
                built = 1;
                if (st != GS_ST_OK)
                    break;
                lim = gs_need_lim(s);
            }
            res = 0;
            /* this thread's rows (the list may have been rebuilt) */
            k0 = s->start[p0];
            k1 = s->start[p1];
            if (fr) {
                gs_fr_outgoing(s, dt, p0, p1, &xin);
                gs_bar_timed(&tm.bar, &ls, &waited);
                gs_step_slots(&tm, dn)[t].v[1] = gs_fr_own(s, dt, p0, p1, &xin, fclean, 0);
            } else {
                /* the overlaps: on the last step planned, or every step where the
                   block reads them (the protocols) or may end after any step */
                ov_ok = gs_ov_writes == 0 || prep || conv || stop_next
                        || (gs_ov_writes == 1 && dn + 1 >= nsteps);
                gs_step_slots(&tm, dn)[t].v[1] = gs_forces_own(s, pc, mode == 1, p0, p1,
                                                               &xin, clean, ov_ok);
                clean = 0;
            }
            /* the damped and frictional laws read partners' velocities, which their
               owners' kick2 changes; the overlap sum in list order needs every pair's
               overlap.  Pure springs (mode 0) read positions only, and those move
               after the step's last barrier. */
            /* (the fused pass moves positions, which the others' force passes read:
               it needs this barrier for pure springs too, unless it drifts into the
               second position buffer, dbl) */
            fz = fuse && !stop_next && dn + 1 < nsteps;
            if (prep || mode != 0 || (fz && !dbl))
                gs_bar_timed(&tm.bar, &ls, &waited);
            if (prep && t == 0)
                gs_pair_sums(s, mode);
            if (fz) {
                gs_slot* sl = gs_step_slots(&tm, dn);
                if (dbl) {
                    double* sw;
                    m2n = gs_kick2_drift_to(np, h, c2, dt, gam, s->vel + 2 * p0,
                                            s->frc + 2 * p0, s->invm + p0, pc + 2 * p0,
                                            pn + 2 * p0, s->ref + 2 * p0, mx);
                    sw = pc;
                    pc = pn;
                    pn = sw;
                } else {
                    m2n = gs_kick2_drift(np, h, c2, dt, gam, s->vel + 2 * p0,
                                         s->frc + 2 * p0, s->invm + p0, pc + 2 * p0,
                                         s->ref + 2 * p0, mx);
                }
                sl[t].v[2] = mx[0];
                sl[t].v[3] = mx[1];
                sl[t].v[4] = dn > *done ? gs_slow(waited, t_step) : 0.0;
                dn++;
                drifted = 1;
                clean = 1;          /* gs_kick2_drift zeroed this thread's forces */
                continue;
            }
            if (fr) {
                /* unpack, kick2 and spin kick2 in one pass, the accumulators left zero
                   (the bits of gs_unpack_fr, gs_kick2, gs_spin_kick2) */
                gs_unpack_kick2_fr(np, h, c2, s->f4 + 4 * p0, s->rad + p0,
                                   s->frc + 2 * p0, s->trq + p0, s->vel + 2 * p0,
                                   s->invm + p0, s->omg + p0, s->invI + p0, mx);
                fclean = 1;
            } else {
                gs_kick2(np, h, c2, s->vel + 2 * p0, s->frc + 2 * p0, s->invm + p0, mx);
            }
            gs_step_slots(&tm, dn)[t].v[2] = mx[0];
            gs_step_slots(&tm, dn)[t].v[3] = mx[1];
            /* not the first step: its first barrier also waits for the team to wake */
            gs_step_slots(&tm, dn)[t].v[4] = dn > *done ? gs_slow(waited, t_step) : 0.0;
            if (fr && !conv && !prep && !stop_next && dn + 1 < nsteps) {
                dn++;
                pending = 1;
                continue;
            }
            gs_bar_timed(&tm.bar, &ls, &waited);
            am2 = gs_max_at(gs_step_slots(&tm, dn), nt, 2);
            vm2 = gs_max_at(gs_step_slots(&tm, dn), nt, 3);
            if (t == 0)
                s->ncont = (long)gs_sum_at(gs_step_slots(&tm, dn), nt, 1);
            if (prep)
                nco_prep = gs_sum_at(gs_step_slots(&tm, dn), nt, 1);
            if (bail && gs_max_at(gs_step_slots(&tm, dn), nt, 4) > 0.0)
                slow_end = 1;
            dn++;
            if (t == 0) {
                s->last_mode = mode;
                if (!prep)
                    s->sums_dirty = 1;
            }
            if (!(am2 < 1e300 && vm2 < 1e300)) {
                st = GS_ST_NONFINITE;
                break;
            }
            if (prep) {
                /* ovsum (thread 0, before the last barrier); ncont from the slots */
                double nco = nco_prep, fac;
                double xm = (nco > 0.0 ? s->ovsum / (double)(long)nco : 0.0) / dmean;
                if (conv && am2 < tol2 * dmean * dmean && fabs(xm - xt) < rtol * xt) {
                    st = GS_ST_CONVERGED;
                    break;
                }
                fac = 1.0 + (xt - xm) / lam;
                dmean *= fac;
                for (i = p0; i < p1; i++)
                    s->rad[i] *= fac;
                /* every radius is rescaled before any R_i + R_j is formed */
                gs_bar_timed(&tm.bar, &ls, &waited);
                if (t == 0)
                    s->rmax_cur *= fac;
                gs_pair_radii(k1 - k0, s->prow + k0, s->nbr + k0, s->rad, s->prs + k0);
                /* the next force pass reads other threads' prs too (incoming and
                   outgoing pairs), after the next step's first barrier, which also
                   orders rmax_cur before need_rebuild: no barrier here */
            } else if (conv && am2 < tol2 && vm2 < vtol2) {
                st = GS_ST_CONVERGED;
                break;
            }
            if (stop_next || slow_end)
                break;      /* the step is complete: end the chunk here */
        }
        if (!ov_ok && (st == GS_ST_OK || st == GS_ST_CONVERGED))
            gs_overlaps_own(s, pc, p0, p1);
        if (pc != pown)
            memcpy(pown + 2 * p0, pc + 2 * p0, 2 * np * sizeof(double));
        if (t == 0) {
            int u;
            tm.done = dn;
            tm.out_st = st;
            s->dmean = dmean;
            for (u = 0; u <= nt; u++)
                s->split[u] = b[u];
            s->split_nt = nt;
            s->bal_steps = wsteps;
        }
        s->bal_busy[t] = busy;
    }
    *done = tm.done;
    return tm.out_st;
}

/* ----------------------------------------------------------------- FIRE */
/* FIRE's sums over particles are lane sums (particle q in lane q % 8, each lane one
   chain in ascending q, lanes added in a fixed tree: gs_fire_terms, gs_fire_kick).  The
   team computes every per-particle term on its own contiguous range of particles into
   ftmp, lane by lane (the term of particle q at (q % 8) M + q / 8, M = ceil(N / 8), so
   that a lane is one contiguous segment; the force pass's three terms of a particle as
   one record at 3 ((q % 8) M + q / 8), so its stores fill 8 cache lines at a time, not
   24), and after a barrier forms the lane sums: the same chains, hence the one-thread
   bits.  The per-particle updates thus stay on the
   ranges whose forces the thread computed: before, the team updated the particles of
   its lanes (q % 8), so every cache line of the state moved between the cores at every
   iteration and 2 threads ran FIRE slower than 1 (N = 32768, 2000 iterations: 1.25 s
   against 0.86 s).
   Below gs_fire_split_min particles every thread forms all eight lane sums itself (no
   further barrier); from there on the lanes are split between the threads (thread t
   the lanes 8 t / nt .. 8 (t + 1) / nt - 1), each publishes its lane sums and a second
   barrier lets every thread add the same eight in the same tree.  At N = 131072 every
   thread reading all the terms (3 x 8 N bytes), half of them written by the other core
   in the same iteration, took about a tenth of the 2-thread iteration.
   That is now the form of the rare passes (the first terms of a block, a kick pass
   after a reset) and of the force pass's terms in teams of gs_fire_split_nt (3) or
   more threads above gs_fire_split_min; the force pass of every other team forms them
   as "the chain" (gs_fire_chain_own below): thread 0's lanes in registers, continued
   by every thread over the later threads' terms. */
#define GS_FIRE_SPLIT_MIN 32768
/* 1: FIRE's force passes form the next kick ahead (gs_fire_terms_kick_part; the team's
   gs_fire_terms_range); 0 (tests, benchmarks): every iteration its own kick pass */
static int gs_fire_ahead = 1;
/* iterations that took the kick formed ahead (one-thread blocks, and thread 0 of a
   team), for tests */
static long gs_fire_ahead_n = 0;
static long gs_fire_split_min = GS_FIRE_SPLIT_MIN;
/* and from this many threads (3: a team of two never splits; tests may lower it) */
#define GS_FIRE_SPLIT_NT 3
static int gs_fire_split_nt = GS_FIRE_SPLIT_NT;

/* the slot of particle q's term in a lane-major array of lanes of length M */
static inline long gs_lm(long q, long M)
{
    return (q & 7) * M + (q >> 3);
}

/* terms in lane l of n particles: the q < n with q % 8 == l */
static inline long gs_lane_count(long n, int l)
{
    return n > l ? (n - l + 7) >> 3 : 0;
}

/* acc[8 u + l], l0 <= l < l1, u < c: the chain of lane l of field u of the lane-major
   records x (the record of particle q, S doubles, at S gs_lm(q, M); n particles) from
   0.0 in ascending q, the lanes and fields interleaved so that the chains' adds
   overlap.  Inlined with constant S and c at every call. */
static inline void gs_lanes_part(long n, long M, int S, int c, int l0, int l1,
                                 const double* restrict x, double* restrict acc)
{
    double a[3][8] = {{0.0}};
    long m, cmin = l1 > l0 ? gs_lane_count(n, l1 - 1) : 0;   /* the last lane is shortest */
    int l, u;
    for (m = 0; m < cmin; m++)
        for (l = l0; l < l1; l++)
            for (u = 0; u < c; u++)
                a[u][l] += x[(l * M + m) * S + u];
    for (l = l0; l < l1; l++)
        for (u = 0; u < c; u++) {
            for (m = cmin; m < gs_lane_count(n, l); m++)
                a[u][l] += x[(l * M + m) * S + u];
            acc[8 * u + l] = a[u][l];
        }
}

/* the lane totals of the first c (<= 3) fields of the lane-major records x (S doubles
   each) into out[0 .. c): every thread the same bits; split: each thread its lanes,
   published in tm->lanes[j .. j + c), then a barrier */
static inline void gs_fire_totals(gs_team* tm, int split, long n, long M, int t, int nt,
                                  const double* x, int S, int c, int j, double* out,
                                  int* ls, double* waited)
{
    double acc[24];
    int u, l, l0 = split ? 8 * t / nt : 0, l1 = split ? 8 * (t + 1) / nt : 8;
    gs_lanes_part(n, M, S, c, l0, l1, x, acc);
    if (!split) {
        for (u = 0; u < c; u++)
            out[u] = gs_lanes_total(acc + 8 * u);
        return;
    }
    for (u = 0; u < c; u++)
        for (l = l0; l < l1; l++)
            tm->lanes[j + u][l] = acc[8 * u + l];
    gs_bar_timed(&tm->bar, ls, waited);
    for (u = 0; u < c; u++)
        out[u] = gs_lanes_total(tm->lanes[j + u]);
}

/* FIRE's terms in a team that does not split its lane sums (the "chain": below
   gs_fire_split_min particles or gs_fire_split_nt threads, so every team of two).
   Thread 0 owns particles 0..b1-1, so its lanes start at 0.0 as one thread's do: it
   forms its terms into eight lane accumulators per field in its force pass (the
   one-thread gs_fire_terms_part / gs_fire_terms_kick_part: vector adds, no stores)
   and publishes them in tm->lanes[1..3]; every later thread stores its particles'
   terms, tc[q], tc[n + q] and tc[2 n + q] (F.v, |F|^2, |v'|^2), contiguous by particle.
   After the barrier every thread continues thread 0's chains over the stored terms
   b1..n-1 (lane q % 8, ascending q): the chains of one thread over all particles, so
   the one-thread bits, with no further barrier, no lane-major record stores (eight
   store streams, scalar) and thread 0's half of the terms never leaving its core.
   Before this, a team of two formed every term into records and the lane sums after
   the barrier, split between the threads above 32768 particles with a second barrier
   (at N = 8192 on the AMD EPYC guest the terms, lane sums and that barrier's wait
   took 45 % of the team's FIRE pass). */
__attribute__((always_inline)) static inline double gs_fire_store_body(long p0, long p1,
        const double* restrict frc, const double* restrict vel,
        const double* restrict invm, int kick, double dts, double* restrict spec,
        double* restrict tP, double* restrict tF, double* restrict tV)
{
    double am2 = 0.0;
    long q;
    #pragma omp simd reduction(max:am2)
    for (q = p0; q < p1; q++) {
        /* the arithmetic of gs_fire_terms_body, term for term */
        double fx = frc[2 * q], fy = frc[2 * q + 1];
        double f2 = fx * fx + fy * fy;
        double a2 = f2 * invm[q] * invm[q];
        am2 = a2 > am2 ? a2 : am2;
        tP[q] = fx * vel[2 * q] + fy * vel[2 * q + 1];
        tF[q] = f2;
        if (kick) {
            double vx = vel[2 * q] + dts * fx * invm[q];
            double vy = vel[2 * q + 1] + dts * fy * invm[q];
            spec[2 * q] = vx;
            spec[2 * q + 1] = vy;
            tV[q] = vx * vx + vy * vy;
        }
    }
    return am2;
}

GS_CLONES static double gs_fire_store(long p0, long p1, const double* restrict frc,
        const double* restrict vel, const double* restrict invm, double* restrict tc,
        long n)
{
    return gs_fire_store_body(p0, p1, frc, vel, invm, 0, 0.0, NULL, tc, tc + n, NULL);
}

GS_CLONES static double gs_fire_store_kick(long p0, long p1, const double* restrict frc,
        const double* restrict vel, const double* restrict invm, double dts,
        double* restrict spec, double* restrict tc, long n)
{
    return gs_fire_store_body(p0, p1, frc, vel, invm, 1, dts, spec, tc, tc + n,
                              tc + 2 * n);
}

/* acc[8 u + l] += x[u n + q] for the particles q = a..b-1 of lane l = q % 8, ascending
   q, fields u < c (the chains of gs_fire_terms_body, continued) */
GS_CLONES static void gs_fire_chain(long a, long b, long n, int c,
                                    const double* restrict x, double* restrict acc)
{
    long q, i, l, head = (a + 7) / 8 * 8;
    int u;
    if (head > b)
        head = b;
    for (u = 0; u < c; u++) {
        const double* restrict y = x + u * n;
        double* restrict w = acc + 8 * u;
        for (q = a; q < head; q++)
            w[q % 8] += y[q];
        for (i = head; i + 8 <= b; i += 8) {
            #pragma omp simd
            for (l = 0; l < 8; l++)
                w[l] += y[i + l];
        }
        for (q = i > head ? i : head; q < b; q++)
            w[q % 8] += y[q];
    }
}

/* thread t's terms of particles p0..p1-1 for the chain (above; spec: the kick formed
   ahead with step dts, else NULL); returns the range's max |F/m|^2 */
static double gs_fire_chain_own(gs_team* tm, const Sys* s, const double* vel, int t,
                                long p0, long p1, double dts, double* spec)
{
    double am2;
    if (t > 0)
        return spec ? gs_fire_store_kick(p0, p1, s->frc, vel, s->invm, dts, spec,
                                         s->ftmp, s->n)
                    : gs_fire_store(p0, p1, s->frc, vel, s->invm, s->ftmp, s->n);
    {
        double sp[8] = {0.0}, sf[8] = {0.0}, sv[8] = {0.0};
        int l;
        am2 = spec ? gs_fire_terms_kick_part(p0, p1, s->frc, vel, s->invm, sp, sf, 0.0,
                                             dts, spec, sv)
                   : gs_fire_terms_part(p0, p1, s->frc, vel, s->invm, sp, sf, 0.0);
        for (l = 0; l < 8; l++) {
            tm->lanes[1][l] = sp[l];
            tm->lanes[2][l] = sf[l];
            tm->lanes[3][l] = sv[l];
        }
    }
    return am2;
}

/* after the barrier that follows every thread's gs_fire_chain_own: the totals of the
   first c (2 or 3) fields, thread 0's lanes continued over the terms b1..n-1 */
static void gs_fire_chain_totals(const gs_team* tm, const Sys* s, long b1, int c,
                                 double* out)
{
    double acc[24];
    int u, l;
    for (u = 0; u < c; u++)
        for (l = 0; l < 8; l++)
            acc[8 * u + l] = tm->lanes[1 + u][l];
    gs_fire_chain(b1, s->n, s->n, c, s->ftmp, acc);
    for (u = 0; u < c; u++)
        out[u] = gs_lanes_total(acc + 8 * u);
}

/* v += dt F/m on particles p0..p1-1 (vel: the velocities in use); v2 lane-major (lanes
   of length M) = |v_q|^2 (the terms of gs_fire_kick) */
static void gs_fire_kick_range(const Sys* s, double* restrict vel, long p0, long p1,
                               double dt, double* restrict v2, long M)
{
    long q;
    const double* restrict frc = s->frc;
    const double* restrict invm = s->invm;
    for (q = p0; q < p1; q++) {
        double vx = vel[2 * q] + dt * frc[2 * q] * invm[q];
        double vy = vel[2 * q + 1] + dt * frc[2 * q + 1] * invm[q];
        vel[2 * q] = vx;
        vel[2 * q + 1] = vy;
        v2[gs_lm(q, M)] = vx * vx + vy * vy;
    }
}

/* FIRE's terms of particles p0..p1-1 (as gs_fire_terms; vel: the velocities in use)
   into the lane-major records tq of three doubles (lanes of length M): F.v, |F|^2, and
   with spec (not NULL) the next kick formed ahead with step dts (as
   gs_fire_terms_kick_part) into spec and its |v'|^2; returns the range's max |F/m|^2.
   One record a particle keeps the pass at 8 store streams (with one array per term,
   24 and the spec's: 12 % slower FIRE team at N = 131072) */
static double gs_fire_terms_range(const Sys* s, const double* restrict vel, long p0,
                                  long p1, double* restrict tq, long M, double dts,
                                  double* restrict spec)
{
    long q;
    double am2 = 0.0;
    const double* restrict frc = s->frc;
    const double* restrict invm = s->invm;
    if (spec) {
        for (q = p0; q < p1; q++) {
            double fx = frc[2 * q], fy = frc[2 * q + 1];
            double f2 = fx * fx + fy * fy;
            double a2 = f2 * invm[q] * invm[q];
            double vx = vel[2 * q] + dts * fx * invm[q];
            double vy = vel[2 * q + 1] + dts * fy * invm[q];
            double* r = tq + 3 * gs_lm(q, M);
            am2 = a2 > am2 ? a2 : am2;
            r[0] = fx * vel[2 * q] + fy * vel[2 * q + 1];
            r[1] = f2;
            r[2] = vx * vx + vy * vy;
            spec[2 * q] = vx;
            spec[2 * q + 1] = vy;
        }
        return am2;
    }
    for (q = p0; q < p1; q++) {
        double fx = frc[2 * q], fy = frc[2 * q + 1];
        double f2 = fx * fx + fy * fy;
        double a2 = f2 * invm[q] * invm[q];
        double* r = tq + 3 * gs_lm(q, M);
        am2 = a2 > am2 ? a2 : am2;
        r[0] = fx * vel[2 * q] + fy * vel[2 * q + 1];
        r[1] = f2;
    }
    return am2;
}

/* the half step back of FIRE on particles p0..p1-1: x -= dt/2 v, v = 0 */
static void gs_fire_back_range(const Sys* s, double* vel, long p0, long p1, double dt)
{
    long q;
    for (q = p0; q < p1; q++) {
        s->pos[2 * q] -= 0.5 * dt * vel[2 * q];
        vel[2 * q] = 0.0;
        s->pos[2 * q + 1] -= 0.5 * dt * vel[2 * q + 1];
        vel[2 * q + 1] = 0.0;
    }
}

#define GS_ST_FIRE_STUCK 3

/* fire_block of _engine.pyx with the team: same arguments, same results */
int gs_fire_block_par(Sys* s, long until, double tol, FireCtl* f, int resume,
                      gs_build_fn pre, int bail)
{
    gs_team tm;
    FireCtl out = *f;
    double lim0 = gs_need_lim(s);   /* read before any thread can build */
    memset(&tm, 0, sizeof tm);
    #pragma omp parallel num_threads(s->nthr)
    {
        int t = gs_tid(), nt = gs_nteam(), ls = 0, st = GS_ST_OK, res = resume;
        int ov_ok = 1;      /* this thread's last force pass wrote the overlaps */
        long b[GS_MAXTHR + 1];
        gs_split_start(s, nt, b);
        long n = s->n, p0 = b[t], p1 = b[t + 1];
        gs_xin xin = {0, 0, 0, 0, 0, 0};
        /* busy seconds and iterations of the open window (see gs_rebalance) */
        double busy = s->bal_busy[t], t_prev = 0.0, waited = 0.0;
        long wsteps = s->bal_steps;
        int built = 0;
        double lim = lim0;
        FireCtl c = *f;   /* every thread keeps the same copy of the state */
        double dt = c.dt, alpha = c.alpha;
        double P = 0.0, fn2 = 0.0, vn2, c1, c2, am2, m2, tol2 = tol * tol, tot[3];
        int clean = 0;      /* gs_fire_move zeroed this thread's forces */
        /* per-particle terms, lane-major: records (F.v, |F|^2, |v'|^2 of the kick formed
           ahead) of the force pass in tq, |v|^2 of the kick pass in tv (two arrays: a
           thread may still be forming the lane sums of one while a faster one writes
           the next) */
        long M = (n + 7) / 8;
        double *tq = s->ftmp, *tv = s->ftmp + 24 * M;
        /* the velocities in use and the other buffer, which the force pass fills with
           the next kick formed ahead (every thread swaps the two at the same
           iteration, on the same decision) */
        double *vc = s->vel, *vs = s->vel2, *vt, dts, vn2s = 0.0;
        int ahead = 0;
        int split = nt > 1 && nt >= gs_fire_split_nt && n >= gs_fire_split_min;
        long b1;    /* thread 0's range end of the last terms (the chains' seam) */
        __atomic_store_n(&tm.bar.n, nt, __ATOMIC_RELAXED);
        if (!res && c.sums_ok) {
            P = c.P;
            fn2 = c.fn2;
        } else if (!res) {
            gs_fire_terms_range(s, vc, p0, p1, tq, M, 0.0, NULL);
            gs_bar_wait(&tm.bar, &ls);
            gs_fire_totals(&tm, split, n, M, t, nt, tq, 3, 2, 1, tot, &ls, &waited);
            P = tot[0];
            fn2 = tot[1];
        }
        while (c.iteration < until) {
            double t_step = gs_now();
            int win;
            if (t_prev > 0.0 && !built)
                busy += t_step - t_prev - waited;
            t_prev = t_step;
            built = 0;
            waited = 0.0;
            m2 = 0.0;
            if (!res) {
                if (P > 0.0) {
                    c.n_pos += 1;
                    c.n_neg = 0;
                    if (c.n_pos > c.n_delay) {
                        dt = dt * c.f_inc;
                        if (dt > c.dt_max)
                            dt = c.dt_max;
                        alpha = alpha * c.f_alpha;
                    }
                } else {
                    c.n_pos = 0;
                    c.n_neg += 1;
                    if (c.n_neg > c.n_neg_max) {
                        st = GS_ST_FIRE_STUCK;
                        break;
                    }
                    if (c.iteration >= c.n_delay) {
                        if (dt * c.f_dec >= c.dt_min)
                            dt = dt * c.f_dec;
                        alpha = c.alpha0;
                    }
                    c.n_resets += 1;
                    gs_fire_back_range(s, vc, p0, p1, dt);
                }
                if (P > 0.0 && ahead) {
                    /* the last force pass formed this kick (this dt) into vs: no pass,
                       no barrier */
                    vt = vc;
                    vc = vs;
                    vs = vt;
                    vn2 = vn2s;
                    if (t == 0)
                        gs_fire_ahead_n += 1;
                } else {
                    /* tv was last read before the barrier after the previous move */
                    gs_fire_kick_range(s, vc, p0, p1, dt, tv, M);
                    gs_bar_timed(&tm.bar, &ls, &waited);
                    gs_fire_totals(&tm, split, n, M, t, nt, tv, 1, 1, 0, tot, &ls, &waited);
                    vn2 = tot[0];
                }
                if (fn2 > 0.0) {
                    c1 = 1.0 - alpha;
                    c2 = alpha * sqrt(vn2) / sqrt(fn2);
                } else {
                    c1 = 1.0;
                    c2 = 0.0;
                }
                tm.slot[t].v[0] = gs_fire_move(p1 - p0, c1, c2, dt, vc + 2 * p0,
                                               s->frc + 2 * p0, s->pos + 2 * p0,
                                               s->ref + 2 * p0);
                clean = 1;
                if (dt > c.dt_largest)
                    c.dt_largest = dt;
                gs_bar_timed(&tm.bar, &ls, &waited);
                m2 = gs_max_slots(&tm, nt, 0);
            }
            /* every thread takes the same decision from the same m2 and its own copy
               of the limit (taken while nobody builds: thread 0's build rewrites
               rmax_ref / rmax_cur, which gs_need_rebuild reads) */
            if (res || gs_rebuild_past(lim, m2)) {
                st = gs_team_build(s, s->pos, t, nt, p0, p1, &tm, &ls, pre);
                built = 1;
                if (st != GS_ST_OK)
                    break;
                lim = gs_need_lim(s);
            }
            res = 0;
            /* this thread's forces, then their terms (no barrier between: a
               particle's terms need only its own force and velocity) */
            ov_ok = gs_ov_writes == 0 || (gs_ov_writes == 1 && c.iteration + 1 >= until);
            tm.slot[t].v[1] = gs_forces_own(s, s->pos, 0, p0, p1, &xin, clean, ov_ok);
            clean = 0;
            /* the next kick formed ahead where the block goes on (its dt if F.v > 0, as
               decided at the loop's top); vs is read by nobody now (the last pass
               that read it, as vc, ended before the barrier after the move) */
            ahead = gs_fire_ahead && c.iteration + 1 < until;
            dts = dt;
            if (c.n_pos + 1 > c.n_delay) {
                dts = dt * c.f_inc;
                if (dts > c.dt_max)
                    dts = c.dt_max;
            }
            if (split)
                tm.slot[t].v[2] = gs_fire_terms_range(s, vc, p0, p1, tq, M, dts,
                                                      ahead ? vs : NULL);
            else
                tm.slot[t].v[2] = gs_fire_chain_own(&tm, s, vc, t, p0, p1, dts,
                                                    ahead ? vs : NULL);
            b1 = b[1];      /* the seam of these terms, whatever the rebalance does */
            tm.slot[t].v[3] = c.iteration > f->iteration ? gs_slow(waited, t_step) : 0.0;
            /* the window's last iteration: its busy time so far (the end barrier
               left out, as for MD, where the window closes at a step's first one) */
            wsteps += 1;
            win = wsteps >= GS_BAL_W;
            if (win)
                tm.slot[t].v[5] = busy + (built ? 0.0 : gs_now() - t_step - waited);
            gs_bar_timed(&tm.bar, &ls, &waited);
            if (win) {
                /* every force is complete: the next iteration's passes (back, kick,
                   move, forces) all run on the new ranges */
                if (gs_rebalance(n, nt, b, tm.slot)) {
                    p0 = b[t];
                    p1 = b[t + 1];
                    xin.build = 0;
                    xin.pbuild = 0;
                    clean = 0;
                }
                busy = 0.0;
                wsteps = 0;
                t_prev = 0.0;   /* the next window starts at the next iteration */
            }
            c.iteration += 1;
            if (!split)
                gs_fire_chain_totals(&tm, s, b1, ahead ? 3 : 2, tot);
            else if (ahead)
                gs_fire_totals(&tm, split, n, M, t, nt, tq, 3, 3, 1, tot, &ls, &waited);
            else
                gs_fire_totals(&tm, split, n, M, t, nt, tq, 3, 2, 1, tot, &ls, &waited);
            P = tot[0];
            fn2 = tot[1];
            vn2s = ahead ? tot[2] : 0.0;
            am2 = gs_max_slots(&tm, nt, 2);
            c.max_acc = sqrt(am2);
            if (t == 0)
                s->ncont = (long)gs_sum_slots(&tm, nt, 1);
            if (!(am2 < 1e300)) {
                st = GS_ST_NONFINITE;
                break;
            }
            if (am2 < tol2) {
                st = GS_ST_CONVERGED;
                break;
            }
            if (bail && gs_max_slots(&tm, nt, 3) > 0.0)
                break;      /* the iteration is complete: end the chunk here */
        }
        if (!ov_ok && (st == GS_ST_OK || st == GS_ST_CONVERGED || st == GS_ST_FIRE_STUCK))
            gs_overlaps_own(s, s->pos, p0, p1);
        /* the velocities back into s->vel, each thread its range (the ranges are every
           thread's same copy, so they cover every particle once) */
        if (vc != s->vel)
            memcpy(s->vel + 2 * p0, vc + 2 * p0, 2 * (p1 - p0) * sizeof(double));
        if (t == 0) {
            int u;
            tm.out_st = st;
            c.dt = dt;
            c.alpha = alpha;
            c.P = P;
            c.fn2 = fn2;
            out = c;
            for (u = 0; u <= nt; u++)
                s->split[u] = b[u];
            s->split_nt = nt;
            s->bal_steps = wsteps;
        }
        s->bal_busy[t] = busy;
    }
    *f = out;
    s->last_mode = 0;
    s->sums_dirty = 1;
    return tm.out_st;
}

/* ------------------------------------------------------- thread-count choice
   Every thread count gives the same bits, so the number of threads can be chosen per
   chunk of steps by speed alone: the blocks run in chunks of about GS_CHUNK_S seconds
   (a quarter of that for the slower choice),
   each with one thread or with the whole team, timed; the faster one is used, and the
   other is timed again now and then (often when the two are close, rarely when it is
   far slower: at most about GS_PROBE_COST of the time goes to such probes).  A team
   whose threads do not get a core (a busy machine) thus falls back to one thread, and
   small systems, where the barriers cost more than the split saves, run on one. */
#define GS_CHUNK_S 16e-3
static double gs_chunk_s = GS_CHUNK_S;   /* tests may shorten the chunks */
#define GS_PROBE_COST 0.03
/* seconds per particle-step assumed before anything is measured */
#define GS_GUESS_S 1.5e-8


/* A team found slower than one thread in fewer than GS_TRUST timed chunks is timed
   again after GS_TRUST_EVERY one-thread chunks, not after 8 or more: a team's first
   timed chunks can be slow for reasons that do not last (a vCPU descheduled for a
   moment; a bailed first chunk counts up to 2 x the 15 ns guess), and with one-thread
   chunks of 16 ms, 8 of them were half of a 2000-step run at N = 8192.  On the AMD
   EPYC Zen 4 guest the first auto run of each size in a process (bench_thread_choice.py
   workloads) ran 1.50 s against the fixed team's 1.12 s at N = 131072 and 0.229 s
   against 0.134 s at 8192 (the team's first estimate 16.1 ns, 7.7 ns later).  Only the
   team's young estimate is retimed early: doing the same for one thread's (the team
   faster) cost a FIRE re-relaxation at N = 8192, 25 ms, a tenth of its time. */
#define GS_TRUST 3
#define GS_TRUST_EVERY 2

/* 1: run the next chunk with the team, 0: with one thread */
static int gs_pick(const Sys* s, int w)
{
    double e1 = s->est1[w], eT = s->estT[w], r;
    long every;
    int best;
    if (eT <= 0.0)
        return 1;
    if (e1 <= 0.0)
        return 0;
    best = eT <= e1;
    r = best ? e1 / eT : eT / e1;
    every = (long)(0.25 * (r - 1.0) / GS_PROBE_COST);
    if (every < 8)
        every = 8;
    if (every > 256)
        every = 256;     /* about 4 s of chunks: a core lost for a moment comes back */
    if (!best && s->measT[w] < GS_TRUST)
        every = GS_TRUST_EVERY;   /* the team slower, by a young estimate */
    return s->since[w] >= every ? !best : best;
}

/* a team measured at least GS_CLEAR times faster than one thread runs chunks
   GS_LONG times longer: each team chunk costs a parallel region, a first step or
   iteration without its fused or formed-ahead pass and the regathering of the incoming
   pairs, and with 16 ms chunks at N = 131072 (14 MD steps) the choice ran 1.06x and
   0.98x the fixed team's time against 1.01x and 0.92x with 64 ms chunks (2 threads,
   two in-process runs of 8 rounds, AMD EPYC guest).  A team that slows down still
   ends its chunk at the first slow step (bail), and the probes of one thread keep
   their length, a quarter of GS_CHUNK_S */
#define GS_CLEAR 1.3
#define GS_LONG 4.0

/* steps of the next chunk (a quarter of it to time the slower choice again) */
static long gs_chunk(const Sys* s, int w, int team)
{
    double e = team ? s->estT[w] : s->est1[w];
    double o = team ? s->est1[w] : s->estT[w];
    double c;
    if (e <= 0.0)
        e = GS_GUESS_S;   /* not measured yet: a chunk long enough to time */
    c = gs_chunk_s / (e * (double)s->n);
    if (o > 0.0 && o < e)
        c *= 0.25;
    else if (team && o > GS_CLEAR * e)
        c *= GS_LONG;
    if (c < 2.0)
        return 2;
    if (c > 1e6)
        return 1000000;
    return (long)c;
}

static void gs_record(Sys* s, int w, int team, double sec, long steps, int bailed)
{
    double x, *e;
    int best;
    if (steps <= 0)
        return;
    best = (s->estT[w] > 0.0 && s->est1[w] > 0.0) ? (s->estT[w] <= s->est1[w]) : team;
    x = sec / ((double)steps * (double)s->n);
    if (team && bailed) {
        /* a team chunk cut short by one slow step (its threads did not both get a
           core then) says little of the team's speed: it counts as at most twice the
           one-thread figure (or the guess), so the team is timed again within about
           8 chunks.  Taken in full, one such first or probing chunk (on the AMD
           guest, whose cores slow down by 1.5-2x for tenths of a second) sent whole
           runs of 0.4 s at N = 8192 to one thread for up to 256 chunks */
        double cap = 2.0 * (s->est1[w] > 0.0 ? s->est1[w] : GS_GUESS_S);
        if (x > cap)
            x = cap;
    }
    e = team ? &s->estT[w] : &s->est1[w];
    if (*e <= 0.0 || (team != best && (x < *e || bailed))) {
        /* first measurement, or a probe of the other choice that found it faster than
           its (stale) estimate, or a team probe that ended early because its threads
           did not get their cores (bailed, see gs_slow): taken at once */
        *e = x;
    } else if (bailed) {
        /* the team in use, and its threads lost their cores: the busy-machine signal
           weighs up to 2 x the estimate, so one such chunk moves the estimate by at
           most 1.4 x and two in a row by 1.96 x: a single one (a host that stalled a
           vCPU once: measured 42.8 against 5.7 ns per particle-step) no longer sends
           a run to one thread where the team is more than 1.4 x faster, a lasting one
           does within a few chunks */
        if (x > 2.0 * *e)
            x = 2.0 * *e;
        *e = 0.6 * *e + 0.4 * x;
    } else {
        /* otherwise a moving average in which one chunk weighs as at most 1.5 x the
           estimate: a single slow chunk (a descheduled core, another process) neither
           flips the choice nor locks the other one out for long, while a lasting
           slowdown (a busy machine) moves the estimate by 1.2 x per chunk */
        if (x > 1.5 * *e)
            x = 1.5 * *e;
        *e = 0.6 * *e + 0.4 * x;
    }
    if (team)
        s->measT[w] += 1;
    if (team == best)
        s->since[w] += 1;
    else
        s->since[w] = 0;
}

/* after a chunk of the timed drivers (w: 0 md, 1 FIRE) that ran from step d0 towards
   end and stopped at done with status st: count its steps, and time it (builds left
   out) unless a stop cut it to less than half its steps, whose fixed cost would then be
   spread over too few; a team chunk that ended early with status OK bailed */
static void gs_account(Sys* s, int w, int team, int st, long d0, long done, long end,
                       double t0, double tb)
{
    if (team)
        s->stepsT[w] += done - d0;
    else
        s->steps1[w] += done - d0;
    if (st == GS_ST_OK || 2 * (done - d0) >= end - d0)
        gs_record(s, w, team, gs_now() - t0 - (s->tbuild - tb), done - d0,
                  team && st == GS_ST_OK && done < end);
}

typedef int (*gs_md_fn)(Sys*, long, double, double, int, int, double, double, int, double,
                        double, double, long*, int);
typedef int (*gs_fire_fn)(Sys*, long, double, FireCtl*, int);

/* md_block in timed chunks, each with one thread (serial) or the team */
int gs_md_adaptive(Sys* s, long nsteps, double dt, double gam, int mode, int conv,
                   double tol, double vtol, int prep, double xt, double lam, double rtol,
                   long* done, int resume, gs_md_fn serial, gs_build_fn pre)
{
    int st = GS_ST_OK, team;
    long end, d0;
    double t0, tb;
    if (s->estT[0] <= 0.0 && *done < nsteps) {
        /* a first team chunk (thread start-up): not timed */
        end = *done + 2 < nsteps ? *done + 2 : nsteps;
        d0 = *done;
        st = gs_md_block_par(s, end, dt, gam, mode, conv, tol, vtol, prep, xt, lam, rtol,
                             done, resume, pre, 1);
        s->stepsT[0] += *done - d0;
        resume = 0;
        if (st != GS_ST_OK)
            return st;
    }
    while (*done < nsteps) {
        team = gs_pick(s, 0);
        end = *done + gs_chunk(s, 0, team);
        if (end > nsteps)
            end = nsteps;
        d0 = *done;
        tb = s->tbuild;
        t0 = gs_now();
        if (team)
            st = gs_md_block_par(s, end, dt, gam, mode, conv, tol, vtol, prep, xt, lam,
                                 rtol, done, resume, pre, 1);
        else {
            s->serial_only = 1;
            st = serial(s, end, dt, gam, mode, conv, tol, vtol, prep, xt, lam, rtol, done,
                        resume);
            s->serial_only = 0;
        }
        gs_account(s, 0, team, st, d0, *done, end, t0, tb);
        resume = 0;
        if (st != GS_ST_OK)
            return st;
    }
    return st;
}

/* fire_block in timed chunks (as gs_md_adaptive) */
int gs_fire_adaptive(Sys* s, long until, double tol, FireCtl* f, int resume,
                     gs_fire_fn serial, gs_build_fn pre)
{
    int st = GS_ST_OK, team;
    long end, d0;
    double t0, tb;
    f->sums_ok = 0;
    if (s->estT[1] <= 0.0 && f->iteration < until) {
        /* a first team chunk (thread start-up): not timed */
        end = f->iteration + 2 < until ? f->iteration + 2 : until;
        d0 = f->iteration;
        st = gs_fire_block_par(s, end, tol, f, resume, pre, 1);
        s->stepsT[1] += f->iteration - d0;
        resume = 0;
        if (st != GS_ST_OK) {
            f->sums_ok = 0;
            return st;
        }
        f->sums_ok = 1;
    }
    while (f->iteration < until) {
        team = gs_pick(s, 1);
        end = f->iteration + gs_chunk(s, 1, team);
        if (end > until)
            end = until;
        d0 = f->iteration;
        tb = s->tbuild;
        t0 = gs_now();
        if (team)
            st = gs_fire_block_par(s, end, tol, f, resume, pre, 1);
        else {
            s->serial_only = 1;
            st = serial(s, end, tol, f, resume);
            s->serial_only = 0;
        }
        gs_account(s, 1, team, st, d0, f->iteration, end, t0, tb);
        resume = 0;
        if (st != GS_ST_OK)
            break;
        /* the chunk ended after a force pass: its F.v and |F|^2 hold for the next */
        f->sums_ok = 1;
    }
    f->sums_ok = 0;
    return st;
}

#endif
