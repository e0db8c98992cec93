/* Pair and particle kernels of granstoch's compiled engine, in plain C.

   Included by granstoch/_core/_engine.pyx (``cdef extern from "engine_kernels.h"``); every
   function is static, so the header belongs to that one translation unit.

   One flat, branch-free, SIMD loop over the listed pairs writes the pair forces into
   a buffer; a second scalar pass scatters them onto the particles in the same order as
   a row-by-row loop would (one thread, and each thread of a team on its range of
   rows: block by block through a small buffer, see gs_forces_nf here and
   gs_forces_own / gs_fr_own in gs_threads.h), so
   the forces are bit-for-bit those of the scalar kernel; the one-thread frictionless
   pass of an engine up to 131072 particles instead lets every particle collect its
   pairs' forces in that order in a register (the pull form, gs_forces_nf_pull), with
   the same bits (no FMA contraction:
   -ffp-contract=off; vector sqrt and division are correctly rounded like the scalar
   ones).  On x86-64 with GCC the loops are compiled for AVX-512, AVX2 and baseline,
   picked at load time (target_clones); on a CPU with AVX2 but no AVX-512 the pair
   loops, the MD step's fused second kick and drift and the frictional half-step
   passes run hand-written AVX2 forms instead (gs_avx2.h: GCC's AVX2 clones of the
   pair loops are scalar), with the same bits.

   Array layout: positions, velocities and forces are (N, 2) row-major doubles
   (x at 2 i, y at 2 i + 1); per-pair arrays are indexed by the list slot k; ``row[k]``
   and ``nbr[k]`` are the two particles of slot k (row[k] < nbr[k] up to the image
   shift), ``sh[2 k]``, ``sh[2 k + 1]`` the partner's image shift (-1, 0, 1: the list
   wraps the positions into the box when it is built), whose offset sh L [sigma_bar] the
   loops form themselves (two bytes a pair read instead of two doubles).  Units are
   the scene's: lengths in sigma_bar, forces in k_n sigma_bar, time in the MD time unit.
*/
#ifndef GRANSTOCH_ENGINE_KERNELS_H
#define GRANSTOCH_ENGINE_KERNELS_H

#include <limits.h>
#include <math.h>
#include <string.h>
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define GS_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define GS_CLONES
#endif

/* pairs per block of the blocked force passes (gs_forces_nf, below); every pair loop
   is called on at most this many pairs */
#define GS_BLK 256

/* the image offsets sh L of pairs k0..k1-1 (k1 - k0 <= GS_BLK) into ox[k - k0],
   oy[k - k0].  The compiler's pair loops read them from this L1 buffer rather than
   converting the one-byte shifts inline: with a byte type in the loop GCC picks the
   vector length by the byte (its AVX-512 clone went from 8 pairs a vector to 64 and
   spilled, three times the instructions); the conversion alone vectorises well. */
GS_CLONES static void gs_offsets(long k0, long k1, const signed char* restrict sh,
        double L, double* restrict ox, double* restrict oy)
{
    long k;
    for (k = k0; k < k1; k++) {
        ox[k - k0] = sh[2 * k] * L;
        oy[k - k0] = sh[2 * k + 1] * L;
    }
}

/* separation (dx, dy) = x_j + (ox, oy) - x_i of a listed pair (partner j on the image
   the list recorded, offset sh L); returns its square.  Every pair loop forms it this
   way, so a contact in one loop is a contact in all. */
static inline double gs_sep(int i, int j, double ox, double oy, const double* restrict pos,
        double* dx, double* dy)
{
    double x = pos[2 * j] + ox - pos[2 * i];
    double y = pos[2 * j + 1] + oy - pos[2 * i + 1];
    *dx = x;
    *dy = y;
    return x * x + y * y;
}

/* frictionless pairs k0..k1-1 (k1 - k0 <= GS_BLK, as for every pair loop here: the
   offsets' buffer; every caller runs blocks of at most GS_BLK): force on j (pf[2 (k - k0)], pf[2 (k - k0) + 1]: pf is
   relative to k0, so a caller can pass a small block buffer; 0 if not touching),
   overlap (pov[k - k0], relative to k0 as well; 0 if not touching); prs[k] = R_i + R_j of the pair (kept by the list, so
   the loop gathers no radii); returns the number of contacts */
GS_CLONES static double gs_pairs_nf_ref(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict prs,
        const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        int damped, double* restrict pf, double* restrict pov)
{
    double ox[GS_BLK], oy[GS_BLK];
    gs_offsets(k0, k1, sh, L, ox, oy);
    double nco = 0.0;
    long k;
    if (damped) {
        #pragma omp simd reduction(+:nco)
        for (k = k0; k < k1; k++) {
            int i = row[k], j = nbr[k];
            double dx, dy, d2 = gs_sep(i, j, ox[k - k0], oy[k - k0], pos, &dx, &dy);
            double rs = prs[k];
            double d = sqrt(d2);
            double invd = 1.0 / d;
            double ov = rs - d;
            double fn = kn * ov;
            fn = fn - etan * ((vel[2 * j] - vel[2 * i]) * dx
                              + (vel[2 * j + 1] - vel[2 * i + 1]) * dy) * invd;
            fn = fn * invd;
            int c = d2 < rs * rs;
            pf[2 * (k - k0)] = c ? fn * dx : 0.0;
            pf[2 * (k - k0) + 1] = c ? fn * dy : 0.0;
            pov[k - k0] = c ? ov : 0.0;
            nco += c ? 1.0 : 0.0;
        }
    } else {
        #pragma omp simd reduction(+:nco)
        for (k = k0; k < k1; k++) {
            int i = row[k], j = nbr[k];
            double dx, dy, d2 = gs_sep(i, j, ox[k - k0], oy[k - k0], pos, &dx, &dy);
            double rs = prs[k];
            double d = sqrt(d2);
            double invd = 1.0 / d;
            double ov = rs - d;
            double fn = kn * ov;
            fn = fn * invd;
            int c = d2 < rs * rs;
            pf[2 * (k - k0)] = c ? fn * dx : 0.0;
            pf[2 * (k - k0) + 1] = c ? fn * dy : 0.0;
            pov[k - k0] = c ? ov : 0.0;
            nco += c ? 1.0 : 0.0;
        }
    }
    return nco;
}

/* frictional pairs k0..k1-1 (see the module doc for the law); advances the springs
   in hist; omr = omega R per particle and prs = R_i + R_j per pair (no radius is
   gathered); pf[2 (k - k0)], pf[2 (k - k0) + 1]: force on j; pfs[k - k0]: f_t . t
   (pf and pfs relative to k0, as in gs_pairs_nf); pov[k]: overlap;
   pyt: |y|^2 */
GS_CLONES static double gs_pairs_fr_ref(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict omr,
        const double* restrict prs, const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        double kt, double etat, double mu, double dt, double* restrict hist,
        double* restrict pf, double* restrict pfs,
        double* restrict pov, double* restrict pyt)
{
    double ox[GS_BLK], oy[GS_BLK];
    gs_offsets(k0, k1, sh, L, ox, oy);
    double nco = 0.0, ikt = 1.0 / kt;
    long k;
    #pragma omp simd reduction(+:nco)
    for (k = k0; k < k1; k++) {
        int i = row[k], j = nbr[k];
        double dx, dy, d2 = gs_sep(i, j, ox[k - k0], oy[k - k0], pos, &dx, &dy);
        double rs = prs[k];
        int c = d2 < rs * rs;
        double d = sqrt(d2);
        double invd = 1.0 / d;
        double ov = rs - d;
        double nx = dx * invd;
        double ny = dy * invd;
        double dvx = vel[2 * j] - vel[2 * i];
        double dvy = vel[2 * j + 1] - vel[2 * i + 1];
        double vn = dvx * nx + dvy * ny;
        double fn = kn * ov - etan * vn;
        double w = omr[i] + omr[j];
        double vtx = dvx - vn * nx + w * ny;
        double vty = dvy - vn * ny - w * nx;
        double hx = hist[2 * k];
        double hy = hist[2 * k + 1];
        double hn = hx * nx + hy * ny;
        hx = hx - hn * nx + vtx * dt;
        hy = hy - hn * ny + vty * dt;
        double ftx = -(kt * hx + etat * vtx);
        double fty = -(kt * hy + etat * vty);
        double fm2 = ftx * ftx + fty * fty;
        double fcap = mu * fabs(fn);
        int slide = fm2 > fcap * fcap;
        double sc = fcap / sqrt(fm2);
        double ftx2 = ftx * sc;
        double fty2 = fty * sc;
        /* the spring at the Coulomb limit; 1/k_t hoisted (a product, not two
           divisions per pair: the loop is bound by its divider) */
        double hx2 = -(ftx2 + etat * vtx) * ikt;
        double hy2 = -(fty2 + etat * vty) * ikt;
        ftx = slide ? ftx2 : ftx;
        fty = slide ? fty2 : fty;
        hx = slide ? hx2 : hx;
        hy = slide ? hy2 : hy;
        hist[2 * k] = c ? hx : 0.0;
        hist[2 * k + 1] = c ? hy : 0.0;
        pf[2 * (k - k0)] = c ? fn * nx + ftx : 0.0;
        pf[2 * (k - k0) + 1] = c ? fn * ny + fty : 0.0;
        pfs[k - k0] = c ? fty * nx - ftx * ny : 0.0;
        pov[k] = c ? ov : 0.0;
        pyt[k] = c ? hx * hx + hy * hy : 0.0;
        nco += c ? 1.0 : 0.0;
    }
    return nco;
}

/* The pair loops every caller uses: the reference loops above, or on a CPU with AVX2
   but no AVX-512 (or an AMD CPU with it) their four-pairs-at-a-time form (gs_avx2.h),
   with the same bits.
   gs_use_avx2: 0 the reference loops, 1 the AVX2 ones (pair loops, the MD step's
   fused second kick and drift, the frictional half-step passes); set once when the
   engine module is imported (gs_avx2_default), switched only by tests. */
#include "gs_avx2.h"
static int gs_use_avx2 = 0;

static int gs_avx2_default(void)
{
    return gs_avx2_ok() == 2 ? 1 : 0;
}

/* 1 if the AVX2 loops can run on this CPU (a test may force them beside AVX-512) */
static int gs_avx2_usable(void)
{
    return gs_avx2_ok() > 0;
}

/* pov NULL: the overlaps are not wanted (the team's MD and FIRE steps before the last
   of a block, gs_threads.h): they go to an L1 scratch instead of the list's per-pair
   array (k1 - k0 <= GS_BLK, as every caller's blocks), so no memory traffic */
static inline double gs_pairs_nf(long k0, long k1, const double* pos, const double* vel,
        const double* prs, const int* row, const int* nbr, const signed char* sh,
        double L, double kn, double etan, int damped, double* pf, double* pov)
{
    double junk[GS_BLK];
#ifdef GS_HAVE_AVX2
    if (gs_use_avx2 == 1)   /* takes pov NULL itself */
        return gs_pairs_nf_x4(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                              pf, pov);
#endif
    if (!pov)
        pov = junk;
    return gs_pairs_nf_ref(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, damped, pf,
                           pov);
}

static inline double gs_pairs_fr(long k0, long k1, const double* pos, const double* vel,
        const double* omr, const double* prs, const int* row, const int* nbr,
        const signed char* sh, double L, double kn, double etan, double kt,
        double etat, double mu, double dt, double* hist, double* pf, double* pfs,
        double* pov, double* pyt)
{
#ifdef GS_HAVE_AVX2
    if (gs_use_avx2 == 1)
        return gs_pairs_fr_x4(k0, k1, pos, vel, omr, prs, row, nbr, sh, L, kn, etan, kt,
                              etat, mu, dt, hist, pf, pfs, pov, pyt);
#endif
    return gs_pairs_fr_ref(k0, k1, pos, vel, omr, prs, row, nbr, sh, L, kn, etan, kt,
                           etat, mu, dt, hist, pf, pfs, pov, pyt);
}

/* scatter of pair forces (pf relative to k0) onto the particles, pair after pair in
   list order: fb[j] += f, fb[i] -= f (the order, hence the bits, of a plain row-by-row
   loop); the (x, y) pair moves as one 128-bit vector, which halves the loads and
   stores.  Partners j >= jlim are left out (a team thread's partners that belong to a
   later thread, which adds them itself; one thread passes LONG_MAX). */
#if defined(__GNUC__)
typedef double gs_v2 __attribute__((vector_size(16)));
static void gs_scatter(long k0, long k1, const int* restrict row,
        const int* restrict nbr, const double* restrict pf, double* restrict fb,
        long jlim)
{
    long k;
    for (k = k0; k < k1; k++) {
        gs_v2 f, a, b;
        int i = row[k], j = nbr[k];
        __builtin_memcpy(&f, pf + 2 * (k - k0), sizeof f);
        if (j < jlim) {
            __builtin_memcpy(&a, fb + 2 * j, sizeof a);
            a = a + f;
            __builtin_memcpy(fb + 2 * j, &a, sizeof a);
        }
        __builtin_memcpy(&b, fb + 2 * i, sizeof b);
        b = b - f;
        __builtin_memcpy(fb + 2 * i, &b, sizeof b);
    }
}
#else
static void gs_scatter(long k0, long k1, const int* row, const int* nbr,
                       const double* pf, double* fb, long jlim)
{
    long k;
    for (k = k0; k < k1; k++) {
        int i = row[k], j = nbr[k];
        const double* f = pf + 2 * (k - k0);
        if (j < jlim) {
            fb[2 * j] += f[0];
            fb[2 * j + 1] += f[1];
        }
        fb[2 * i] -= f[0];
        fb[2 * i + 1] -= f[1];
    }
}
#endif

/* frictional scatter: force and the pair's f_t . t in one 4-wide accumulator per
   particle, f4[4i .. 4i + 3] = (F_x, F_y, sum of f_t . t, unused); the torque is
   T_i = -R_i * f4[4i + 2] (both partners of a pair get -R f_t . t).  The force
   components get the adds of gs_scatter in the same order (a + (-f) == a - f);
   partners j >= jlim left out as there. */
#if defined(__GNUC__)
typedef double gs_v4 __attribute__((vector_size(32)));
GS_CLONES static void gs_scatter_fr(long k0, long k1, const int* restrict row,
        const int* restrict nbr, const double* restrict pf,
        const double* restrict pfs, double* restrict f4, long jlim)
{
    long k;
    for (k = k0; k < k1; k++) {
        int i = row[k], j = nbr[k];
        double fx = pf[2 * (k - k0)], fy = pf[2 * (k - k0) + 1], fs = pfs[k - k0];
        gs_v4 fj = {fx, fy, fs, 0.0}, fi = {-fx, -fy, fs, 0.0}, a, b;
        if (j < jlim) {
            __builtin_memcpy(&a, f4 + 4 * j, sizeof a);
            a = a + fj;
            __builtin_memcpy(f4 + 4 * j, &a, sizeof a);
        }
        __builtin_memcpy(&b, f4 + 4 * i, sizeof b);
        b = b + fi;
        __builtin_memcpy(f4 + 4 * i, &b, sizeof b);
    }
}
#else
static void gs_scatter_fr(long k0, long k1, const int* row, const int* nbr,
                          const double* pf, const double* pfs, double* f4, long jlim)
{
    long k;
    for (k = k0; k < k1; k++) {
        int i = row[k], j = nbr[k];
        const double* f = pf + 2 * (k - k0);
        if (j < jlim) {
            f4[4 * j] += f[0];
            f4[4 * j + 1] += f[1];
            f4[4 * j + 2] += pfs[k - k0];
        }
        f4[4 * i] -= f[0];
        f4[4 * i + 1] -= f[1];
        f4[4 * i + 2] += pfs[k - k0];
    }
}
#endif

/* The one-thread force evaluation: the SIMD pair loop and the scatter run block by
   block over GS_BLK pairs, the block's pair forces in a small buffer that stays in L1
   and is never written to memory.  At large N the pass is bound by memory traffic:
   this took MD at N = 991232 from 28 to 23 ns per particle-step on one core (at
   N = 8192, where everything sits in L2, it changes nothing).  Same pairs, same order,
   same arithmetic: the bits of one pair loop followed by one scatter. */
static double gs_forces_nf(long k0, long k1, const double* pos, const double* vel,
        const double* prs, const int* row, const int* nbr, const signed char* sh,
        double L, double kn, double etan, int damped, double* pov, double* fb)
{
    double buf[2 * GS_BLK], nco = 0.0;
    long k, kb;
    for (k = k0; k < k1; k = kb) {
        kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
        nco += gs_pairs_nf(k, kb, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                           buf, pov ? pov + k : NULL);
        gs_scatter(k, kb, row, nbr, buf, fb, LONG_MAX);
    }
    return nco;
}

/* the same for the frictional law (spring history advanced in hist) */
static double gs_forces_fr(long k0, long k1, const double* pos, const double* vel,
        const double* omr, const double* prs, const int* row, const int* nbr,
        const signed char* sh, double L, double kn, double etan, double kt,
        double etat, double mu, double dt, double* hist, double* pov, double* pyt,
        double* f4)
{
    double buf[2 * GS_BLK], bufs[GS_BLK], nco = 0.0;
    long k, kb;
    for (k = k0; k < k1; k = kb) {
        kb = k + GS_BLK < k1 ? k + GS_BLK : k1;
        nco += gs_pairs_fr(k, kb, pos, vel, omr, prs, row, nbr, sh, L, kn, etan, kt,
                           etat, mu, dt, hist, buf, bufs, pov, pyt);
        gs_scatter_fr(k, kb, row, nbr, buf, bufs, f4, LONG_MAX);
    }
    return nco;
}

/* one thread's accumulators -> frc (N, 2) and trq (N,) */
GS_CLONES static void gs_unpack_fr(long n, const double* restrict f4,
        const double* restrict rad, double* restrict frc, double* restrict trq)
{
    long i;
    #pragma omp simd
    for (i = 0; i < n; i++) {
        frc[2 * i] = f4[4 * i];
        frc[2 * i + 1] = f4[4 * i + 1];
        trq[i] = -(rad[i] * f4[4 * i + 2]);
    }
}

/* prs[k] = R_i + R_j for the listed pairs (after a build or a change of radii) */
static void gs_pair_radii(long m, const int* restrict row, const int* restrict nbr,
        const double* restrict rad, double* restrict prs)
{
    long k;
    for (k = 0; k < m; k++)
        prs[k] = rad[row[k]] + rad[nbr[k]];
}

/* overlaps of the listed pairs k0..k1-1 into ov[k - k0] (-inf if not touching), with
   the arithmetic of gs_pairs_nf (so a contact here is a contact there) */
GS_CLONES static void gs_pair_overlaps(long k0, long k1, const double* restrict pos,
        const double* restrict prs, const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double* restrict ov)
{
    double ox[GS_BLK], oy[GS_BLK];
    gs_offsets(k0, k1, sh, L, ox, oy);
    long k;
    #pragma omp simd
    for (k = k0; k < k1; k++) {
        int i = row[k], j = nbr[k];
        double dx, dy, d2 = gs_sep(i, j, ox[k - k0], oy[k - k0], pos, &dx, &dy);
        double rs = prs[k];
        double d = sqrt(d2);
        ov[k - k0] = d2 < rs * rs ? rs - d : -HUGE_VAL;
    }
}

/* the listed pairs with overlap > min_ov, as (row, partner) into ci, cj; their count */
static long gs_listed_contacts(long m, const double* pos, const double* prs,
        const int* row, const int* nbr, const signed char* sh, double L,
        double min_ov, int* ci, int* cj)
{
    double buf[GS_BLK];
    long k, kb, q, c = 0;
    for (k = 0; k < m; k = kb) {
        kb = k + GS_BLK < m ? k + GS_BLK : m;
        gs_pair_overlaps(k, kb, pos, prs, row, nbr, sh, L, buf);
        for (q = k; q < kb; q++) {
            ci[c] = row[q];
            cj[c] = nbr[q];
            c += buf[q - k] > min_ov;
        }
    }
    return c;
}

/* out = a * b elementwise */
GS_CLONES static void gs_times(long n, const double* restrict a,
        const double* restrict b, double* restrict out)
{
    long i;
    #pragma omp simd
    for (i = 0; i < n; i++)
        out[i] = a[i] * b[i];
}

/* Velocity Verlet per particle i.  The passes below are built from these, so a pass
   that fuses several of them does the same operations in the same order as the
   separate passes (the same bits).  a = (ax, ay) is F/m, formed by the caller. */

/* first half: kick (with background damping) and drift; returns the squared
   displacement since the list build */
static inline double gs_kd1_to(long i, double h, double dt, double gam, double ax,
        double ay, double* restrict vel, const double* pin, double* pout,
        const double* restrict ref)
{
    double vx = vel[2 * i] + h * (ax - gam * vel[2 * i]);
    double vy = vel[2 * i + 1] + h * (ay - gam * vel[2 * i + 1]);
    double x = pin[2 * i] + dt * vx;
    double y = pin[2 * i + 1] + dt * vy;
    vel[2 * i] = vx;
    vel[2 * i + 1] = vy;
    pout[2 * i] = x;
    pout[2 * i + 1] = y;
    double dx = x - ref[2 * i];
    double dy = y - ref[2 * i + 1];
    return dx * dx + dy * dy;
}

/* the same, in place */
static inline double gs_kd1(long i, double h, double dt, double gam, double ax, double ay,
        double* restrict vel, double* restrict pos, const double* restrict ref)
{
    return gs_kd1_to(i, h, dt, gam, ax, ay, vel, pos, pos, ref);
}

/* second half kick, v <- (v + h a) c2; *a2 = |a|^2, *v2 = |v|^2 */
static inline void gs_k21(long i, double h, double c2, double ax, double ay,
        double* restrict vel, double* a2, double* v2)
{
    double vx = (vel[2 * i] + h * ax) * c2;
    double vy = (vel[2 * i + 1] + h * ay) * c2;
    vel[2 * i] = vx;
    vel[2 * i + 1] = vy;
    *a2 = ax * ax + ay * ay;
    *v2 = vx * vx + vy * vy;
}

/* spin, first half kick */
static inline double gs_sk1(long i, double h, double gam, double* restrict omg,
        const double* restrict trq, const double* restrict invI)
{
    double w = omg[i] + h * (trq[i] * invI[i] - gam * omg[i]);
    omg[i] = w;
    return w;
}

/* spin, second half kick; *a2 = (R alpha)^2, *v2 = (R omega)^2 */
static inline void gs_sk21(long i, double h, double c2, double* restrict omg,
        const double* restrict trq, const double* restrict invI,
        const double* restrict rad, double* a2, double* v2)
{
    double w = (omg[i] + h * trq[i] * invI[i]) * c2;
    double ri = rad[i];
    omg[i] = w;
    *a2 = ri * ri * trq[i] * trq[i] * invI[i] * invI[i];
    *v2 = ri * ri * w * w;
}

/* spins, velocity-Verlet first half kick with background damping */
GS_CLONES static void gs_spin_kick(long n, double h, double gam, double* restrict omg,
        const double* restrict trq, const double* restrict invI)
{
    long i;
    #pragma omp simd
    for (i = 0; i < n; i++)
        gs_sk1(i, h, gam, omg, trq, invI);
}

/* spins, second half kick; out[0] = max(out[0], max (R alpha)^2), out[1] likewise
   for (R omega)^2 */
GS_CLONES static void gs_spin_kick2(long n, double h, double c2, double* restrict omg,
        const double* restrict trq, const double* restrict invI,
        const double* restrict rad, double* out)
{
    double am2 = out[0], vm2 = out[1];
    long i;
    #pragma omp simd reduction(max:am2, vm2)
    for (i = 0; i < n; i++) {
        double a2, v2;
        gs_sk21(i, h, c2, omg, trq, invI, rad, &a2, &v2);
        am2 = a2 > am2 ? a2 : am2;
        vm2 = v2 > vm2 ? v2 : vm2;
    }
    out[0] = am2;
    out[1] = vm2;
}

/* velocity-Verlet first half: kick (with background damping), drift; returns the
   largest squared displacement since the list build */
GS_CLONES static double gs_kick_drift(long n, double h, double dt, double gam,
        double* restrict vel, const double* restrict frc, const double* restrict invm,
        double* restrict pos, const double* restrict ref)
{
    double m2 = 0.0;
    long i;
    #pragma omp simd reduction(max:m2)
    for (i = 0; i < n; i++) {
        double d2 = gs_kd1(i, h, dt, gam, frc[2 * i] * invm[i], frc[2 * i + 1] * invm[i],
                           vel, pos, ref);
        m2 = d2 > m2 ? d2 : m2;
    }
    return m2;
}

/* velocity-Verlet second half kick; out[0] = max |a|^2, out[1] = max |v|^2 */
GS_CLONES static void gs_kick2(long n, double h, double c2, double* restrict vel,
        const double* restrict frc, const double* restrict invm, double* out)
{
    double am2 = 0.0, vm2 = 0.0;
    long i;
    #pragma omp simd reduction(max:am2, vm2)
    for (i = 0; i < n; i++) {
        double a2, v2;
        gs_k21(i, h, c2, frc[2 * i] * invm[i], frc[2 * i + 1] * invm[i], vel, &a2, &v2);
        am2 = a2 > am2 ? a2 : am2;
        vm2 = v2 > vm2 ? v2 : vm2;
    }
    out[0] = am2;
    out[1] = vm2;
}

/* Frictional velocity Verlet, one pass per half step.  First half: gs_kick_drift,
   gs_spin_kick and omr = omega R (gs_times, read by the force pass) per particle;
   returns the largest squared displacement since the build.  Second half:
   gs_unpack_fr, gs_kick2 and gs_spin_kick2 (out[0], out[1] as they leave them), and
   the accumulators zeroed for the next force pass. */
GS_CLONES static double gs_kick_drift_fr_ref(long n, double h, double dt, double gam,
        double* restrict vel, const double* restrict frc, const double* restrict invm,
        double* restrict pos, const double* restrict ref, double* restrict omg,
        const double* restrict trq, const double* restrict invI,
        const double* restrict rad, double* restrict omr)
{
    double m2 = 0.0;
    long i;
    #pragma omp simd reduction(max:m2)
    for (i = 0; i < n; i++) {
        double d2 = gs_kd1(i, h, dt, gam, frc[2 * i] * invm[i], frc[2 * i + 1] * invm[i],
                           vel, pos, ref);
        m2 = d2 > m2 ? d2 : m2;
        omr[i] = gs_sk1(i, h, gam, omg, trq, invI) * rad[i];
    }
    return m2;
}

GS_CLONES static void gs_unpack_kick2_fr_ref(long n, double h, double c2,
        double* restrict f4, const double* restrict rad, double* restrict frc,
        double* restrict trq, double* restrict vel, const double* restrict invm,
        double* restrict omg, const double* restrict invI, double* out)
{
    double am2 = 0.0, vm2 = 0.0;
    long i;
    #pragma omp simd reduction(max:am2, vm2)
    for (i = 0; i < n; i++) {
        double a2, v2, b2, u2;
        double fx = f4[4 * i], fy = f4[4 * i + 1];
        trq[i] = -(rad[i] * f4[4 * i + 2]);
        f4[4 * i] = 0.0;
        f4[4 * i + 1] = 0.0;
        f4[4 * i + 2] = 0.0;
        f4[4 * i + 3] = 0.0;
        frc[2 * i] = fx;
        frc[2 * i + 1] = fy;
        gs_k21(i, h, c2, fx * invm[i], fy * invm[i], vel, &a2, &v2);
        gs_sk21(i, h, c2, omg, trq, invI, rad, &b2, &u2);
        am2 = a2 > am2 ? a2 : am2;
        vm2 = v2 > vm2 ? v2 : vm2;
        am2 = b2 > am2 ? b2 : am2;
        vm2 = u2 > vm2 ? u2 : vm2;
    }
    out[0] = am2;
    out[1] = vm2;
}

/* gs_kick_drift_fr_ref and gs_unpack_kick2_fr_ref, or with the AVX2 loops (gs_avx2.h)
   their first 4 floor(n / 4) particles there and the rest here: the same bits */
static double gs_kick_drift_fr(long n, double h, double dt, double gam, double* vel,
        const double* frc, const double* invm, double* pos, const double* ref,
        double* omg, const double* trq, const double* invI, const double* rad,
        double* omr)
{
#ifdef GS_HAVE_AVX2
    if (gs_use_avx2 == 1) {
        long ne = n & ~3L;
        double m2 = gs_kick_drift_fr_x4(ne, h, dt, gam, vel, frc, invm, pos, ref, omg,
                                        trq, invI, rad, omr), t;
        if (ne == n)
            return m2;
        t = gs_kick_drift_fr_ref(n - ne, h, dt, gam, vel + 2 * ne, frc + 2 * ne,
                                 invm + ne, pos + 2 * ne, ref + 2 * ne, omg + ne,
                                 trq + ne, invI + ne, rad + ne, omr + ne);
        return t > m2 ? t : m2;
    }
#endif
    return gs_kick_drift_fr_ref(n, h, dt, gam, vel, frc, invm, pos, ref, omg, trq, invI,
                                rad, omr);
}

static void gs_unpack_kick2_fr(long n, double h, double c2, double* f4,
        const double* rad, double* frc, double* trq, double* vel, const double* invm,
        double* omg, const double* invI, double* out)
{
#ifdef GS_HAVE_AVX2
    if (gs_use_avx2 == 1) {
        long ne = n & ~3L;
        double r[2], t[2];
        gs_unpack_kick2_fr_x4(ne, h, c2, f4, rad, frc, trq, vel, invm, omg, invI, r);
        if (ne == n) {
            out[0] = r[0];
            out[1] = r[1];
            return;
        }
        gs_unpack_kick2_fr_ref(n - ne, h, c2, f4 + 4 * ne, rad + ne, frc + 2 * ne,
                               trq + ne, vel + 2 * ne, invm + ne, omg + ne, invI + ne, t);
        out[0] = t[0] > r[0] ? t[0] : r[0];
        out[1] = t[1] > r[1] ? t[1] : r[1];
        return;
    }
#endif
    gs_unpack_kick2_fr_ref(n, h, c2, f4, rad, frc, trq, vel, invm, omg, invI, out);
}

/* the second half kick of a step and the kick and drift of the next as one pass (the
   bits of gs_kick2 followed by gs_kick_drift; a = F/m formed once: both passes form
   the same product), the drifted positions written to pout
   (pin == pout: in place).  The team's MD keeps two position buffers, so that a
   thread drifts while the others' force passes still read the positions of the step
   (no barrier between).  ``omp simd``: each particle reads and writes only its own
   slots, so pin and pout may be the same array. */
GS_CLONES static double gs_kick2_drift_to_ref(long n, double h, double c2, double dt,
        double gam, double* restrict vel, double* restrict frc,
        const double* restrict invm, const double* pin, double* pout,
        const double* restrict ref, double* out)
{
    double am2 = 0.0, vm2 = 0.0, m2 = 0.0;
    long i;
    #pragma omp simd reduction(max:am2, vm2, m2)
    for (i = 0; i < n; i++) {
        double a2, v2;
        double ax = frc[2 * i] * invm[i];
        double ay = frc[2 * i + 1] * invm[i];
        frc[2 * i] = 0.0;
        frc[2 * i + 1] = 0.0;
        gs_k21(i, h, c2, ax, ay, vel, &a2, &v2);
        am2 = a2 > am2 ? a2 : am2;
        vm2 = v2 > vm2 ? v2 : vm2;
        double d2 = gs_kd1_to(i, h, dt, gam, ax, ay, vel, pin, pout, ref);
        m2 = d2 > m2 ? d2 : m2;
    }
    out[0] = am2;
    out[1] = vm2;
    return m2;
}

/* gs_kick2_drift_to_ref, or with the AVX2 loops (gs_avx2.h) its even part there and
   the last particle of an odd n here: the same bits */
static double gs_kick2_drift_to(long n, double h, double c2, double dt, double gam,
        double* vel, double* frc, const double* invm, const double* pin, double* pout,
        const double* ref, double* out)
{
#ifdef GS_HAVE_AVX2
    if (gs_use_avx2 == 1) {
        double r[3], t[2], m2;
        long ne = n & ~1L;
        gs_kick2_drift_x4(ne, h, c2, dt, gam, vel, frc, invm, pin, pout, ref, r);
        if (ne == n) {
            out[0] = r[0];
            out[1] = r[1];
            return r[2];
        }
        m2 = gs_kick2_drift_to_ref(n - ne, h, c2, dt, gam, vel + 2 * ne, frc + 2 * ne,
                                   invm + ne, pin + 2 * ne, pout + 2 * ne, ref + 2 * ne, t);
        out[0] = t[0] > r[0] ? t[0] : r[0];
        out[1] = t[1] > r[1] ? t[1] : r[1];
        return m2 > r[2] ? m2 : r[2];
    }
#endif
    return gs_kick2_drift_to_ref(n, h, c2, dt, gam, vel, frc, invm, pin, pout, ref, out);
}

/* the same in place; returns the largest squared displacement, out[0] = max |a|^2,
   out[1] = max |v|^2 */
static double gs_kick2_drift(long n, double h, double c2, double dt, double gam,
        double* vel, double* frc, const double* invm, double* pos, const double* ref,
        double* out)
{
    return gs_kick2_drift_to(n, h, c2, dt, gam, vel, frc, invm, pos, pos, ref, out);
}

/* FIRE helpers.  Sums over particles use GS_LANES fixed accumulators (particle i
   goes to lane i % GS_LANES, the lanes are added in a fixed tree at the end): the
   loops vectorise without any reassociation by the compiler, so every ISA clone
   gives the same bits, and the sums are not one long chain of dependent adds. */
#define GS_LANES 8
static double gs_lanes_total(const double* a)
{
    return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
}

/* particle q's FIRE terms into lane q % GS_LANES (the ranges' scalar head and tail;
   the vector body forms the same terms); returns max(am2, |F_q / m_q|^2) */
static inline double gs_fire_term1(long q, const double* frc, const double* vel,
        const double* invm, double* sp, double* sf, double am2)
{
    double fx = frc[2 * q], fy = frc[2 * q + 1];
    double f2 = fx * fx + fy * fy;
    double a2 = f2 * invm[q] * invm[q];
    sp[q % GS_LANES] += fx * vel[2 * q] + fy * vel[2 * q + 1];
    sf[q % GS_LANES] += f2;
    return a2 > am2 ? a2 : am2;
}

/* FIRE's next kick formed ahead, with the terms.  Whenever F.v > 0 (nearly every
   iteration of a relaxation) the next iteration starts with the kick v' = v + dts F/m
   and the sum of |v'|^2, and its step size dts is known in advance (the current one,
   or f_inc times it from n_delay on, capped at dt_max); so the pass that forms F.v can
   form v' too, out of place (spec; v itself is still needed by the half step back if
   F.v <= 0 after all), and |v'|^2 into lane q % GS_LANES of sv: the arithmetic and
   lanes of gs_fire_kick, hence its bits.  The iteration then takes spec as its
   velocities and skips its kick pass (gs_fire_block_par, fire_block). */
static inline double gs_fire_term1_kick(long q, const double* frc, const double* vel,
        const double* invm, double* sp, double* sf, double am2, double dts,
        double* spec, double* sv)
{
    double vx = vel[2 * q] + dts * frc[2 * q] * invm[q];
    double vy = vel[2 * q + 1] + dts * frc[2 * q + 1] * invm[q];
    spec[2 * q] = vx;
    spec[2 * q + 1] = vy;
    sv[q % GS_LANES] += vx * vx + vy * vy;
    return gs_fire_term1(q, frc, vel, invm, sp, sf, am2);
}

/* the body of both passes below: kick (a constant at each call, so the compiler drops
   the other branch and vectorises each form on its own) 0 for the terms alone, 1 for
   the terms and the kick formed ahead */
__attribute__((always_inline)) static inline double gs_fire_terms_body(long a, long b,
        const double* restrict frc, const double* restrict vel,
        const double* restrict invm, double* restrict sp, double* restrict sf,
        double am2, int kick, double dts, double* restrict spec, double* restrict sv)
{
    long q, i, l, head = (a + GS_LANES - 1) / GS_LANES * GS_LANES;
    if (head > b)
        head = b;
    for (q = a; q < head; q++)
        am2 = kick ? gs_fire_term1_kick(q, frc, vel, invm, sp, sf, am2, dts, spec, sv)
                   : gs_fire_term1(q, frc, vel, invm, sp, sf, am2);
    for (i = head; i + GS_LANES <= b; i += GS_LANES) {
        #pragma omp simd reduction(max:am2)
        for (l = 0; l < GS_LANES; l++) {
            long r = i + l;
            double fx = frc[2 * r], fy = frc[2 * r + 1];
            double f2 = fx * fx + fy * fy;
            double a2 = f2 * invm[r] * invm[r];
            am2 = a2 > am2 ? a2 : am2;
            sp[l] += fx * vel[2 * r] + fy * vel[2 * r + 1];
            sf[l] += f2;
            if (kick) {
                double vx = vel[2 * r] + dts * fx * invm[r];
                double vy = vel[2 * r + 1] + dts * fy * invm[r];
                spec[2 * r] = vx;
                spec[2 * r + 1] = vy;
                sv[l] += vx * vx + vy * vy;
            }
        }
    }
    for (q = i > head ? i : head; q < b; q++)
        am2 = kick ? gs_fire_term1_kick(q, frc, vel, invm, sp, sf, am2, dts, spec, sv)
                   : gs_fire_term1(q, frc, vel, invm, sp, sf, am2);
    return am2;
}

/* FIRE's sums over particles a..b-1 added into the lanes sp (F.v) and sf (|F|^2),
   particle q into lane q % GS_LANES, in increasing q; returns max(am2, max |F/m|^2).
   Consecutive ranges give the bits of one range (each lane is the same sequence of
   adds), so a force pass can take the particles whose forces are complete. */
GS_CLONES static double gs_fire_terms_part(long a, long b, const double* restrict frc,
        const double* restrict vel, const double* restrict invm, double* restrict sp,
        double* restrict sf, double am2)
{
    return gs_fire_terms_body(a, b, frc, vel, invm, sp, sf, am2, 0, 0.0, NULL, NULL);
}

/* gs_fire_terms_part and the kick formed ahead (above) of particles a..b-1 */
GS_CLONES static double gs_fire_terms_kick_part(long a, long b, const double* restrict frc,
        const double* restrict vel, const double* restrict invm, double* restrict sp,
        double* restrict sf, double am2, double dts, double* restrict spec,
        double* restrict sv)
{
    return gs_fire_terms_body(a, b, frc, vel, invm, sp, sf, am2, 1, dts, spec, sv);
}

/* out[0] = sum F.v, out[1] = sum |F|^2; returns max |F/m|^2 */
static double gs_fire_terms(long n, const double* frc, const double* vel,
        const double* invm, double* out)
{
    double sp[GS_LANES] = {0.0}, sf[GS_LANES] = {0.0};
    double am2 = gs_fire_terms_part(0, n, frc, vel, invm, sp, sf, 0.0);
    out[0] = gs_lanes_total(sp);
    out[1] = gs_lanes_total(sf);
    return am2;
}

/* ------------------------------------------------ the pull form of the force pass
   The one-thread frictionless force pass in two steps: the pair loop writes every
   pair's force to a per-pair array pfa (2 m doubles, then a +0.0 pair at 2 m), and
   each particle then collects ("pulls") its own from it in a register: first the
   pairs where it is the partner (+f, ascending pair index), then its own row's pairs
   (-f, in list order).  That is the order in which gs_scatter adds them on every
   particle (a partner always lies above its row, so all its partner pairs come before
   its row's), so the forces are bit for bit the same; what goes is gs_scatter's
   read-modify-write of every particle through memory, where each add waits for the
   store of the one before (store-to-load forwarding): most of the scatter's samples,
   and 30-40 % of an MD step at N = 8192.

   The slots of particle p are ell[p w .. p w + w - 1] (w: the most slots of any
   particle in this list), offsets into pfa in doubles: nin[p] partner pairs, then its
   row's, then the +0.0 pair (2 m) for the rest; a partner slot adds, a later one
   subtracts (x + (-f) is x - f exactly, and x - (+0.0) == x for every x), so the pull
   runs w slots on every particle without a branch per slot (a slot adds or
   subtracts by a select, not a branch).  gs_pull_index forms
   ell and nin after each list build (the engine does it on first use); it returns 0
   (the engine keeps the scatter) where a particle has more than wmax slots. */
static int gs_pull_on = 1;   /* 0: every engine keeps the scatter (tests, benchmarks) */
/* the most slots (partner pairs plus own row's pairs) of any particle for the pull
   form; a list with more keeps the scatter.  Bidisperse packings near jamming have 7
   at most (N = 8192, skin 0.2) */
#define GS_PULL_WMAX 12

static int gs_pull_index(long n, long m, const int* restrict start,
        const int* restrict nbr, int* restrict nin, int* restrict fill,
        int* restrict ell, int wmax, double* restrict pfa)
{
    long p, k;
    int w = 0;
    memset(nin, 0, n * sizeof(int));
    for (k = 0; k < m; k++)
        nin[nbr[k]]++;
    for (p = 0; p < n; p++) {
        int t = nin[p] + (start[p + 1] - start[p]);
        w = t > w ? t : w;
    }
    if (w == 0 || w > wmax)
        return 0;
    for (p = 0; p < n * (long)w; p++)
        ell[p] = (int)(2 * m);
    for (p = 0; p < n; p++)
        fill[p] = (int)(p * w);
    for (k = 0; k < m; k++)
        ell[fill[nbr[k]]++] = (int)(2 * k);
    for (p = 0; p < n; p++)
        for (k = start[p]; k < start[p + 1]; k++)
            ell[fill[p]++] = (int)(2 * k);
    pfa[2 * m] = 0.0;
    pfa[2 * m + 1] = 0.0;
    return w;
}

/* fb[p] += the pulled forces of particles p0..p1-1 (slot by slot as described), for
   a width w known to the compiler (gs_pull: one loop per width, unrolled, so a
   particle's slots run without a loop branch and the next particle's overlap them) */
#if defined(__GNUC__)
static inline __attribute__((always_inline)) void gs_pull_w(long p0, long p1,
        const int* restrict ell, const int* restrict nin, const int w,
        const double* restrict pfa, double* restrict fb)
{
    long p;
    for (p = p0; p < p1; p++) {
        const int* e = ell + p * w;
        int ni = nin[p], s;
        gs_v2 acc;
        __builtin_memcpy(&acc, fb + 2 * p, sizeof acc);
        for (s = 0; s < w; s++) {
            gs_v2 f;
            __builtin_memcpy(&f, pfa + e[s], sizeof f);
            gs_v2 a = acc + f, b = acc - f;
            acc = s < ni ? a : b;
        }
        __builtin_memcpy(fb + 2 * p, &acc, sizeof acc);
    }
}
#else
static void gs_pull_w(long p0, long p1, const int* ell, const int* nin, int w,
                      const double* pfa, double* fb)
{
    long p;
    int s;
    for (p = p0; p < p1; p++) {
        const int* e = ell + p * w;
        double ax = fb[2 * p], ay = fb[2 * p + 1];
        for (s = 0; s < w; s++) {
            const double* f = pfa + e[s];
            ax = s < nin[p] ? ax + f[0] : ax - f[0];
            ay = s < nin[p] ? ay + f[1] : ay - f[1];
        }
        fb[2 * p] = ax;
        fb[2 * p + 1] = ay;
    }
}
#endif

static void gs_pull(long p0, long p1, const int* ell, const int* nin, int w,
                    const double* pfa, double* fb)
{
    switch (w) {
#define GS_PULL_CASE(W_) case W_: gs_pull_w(p0, p1, ell, nin, W_, pfa, fb); return;
    GS_PULL_CASE(1) GS_PULL_CASE(2) GS_PULL_CASE(3) GS_PULL_CASE(4)
    GS_PULL_CASE(5) GS_PULL_CASE(6) GS_PULL_CASE(7) GS_PULL_CASE(8)
    GS_PULL_CASE(9) GS_PULL_CASE(10) GS_PULL_CASE(11) GS_PULL_CASE(12)
#undef GS_PULL_CASE
    default: gs_pull_w(p0, p1, ell, nin, w, pfa, fb);
    }
}

/* gs_forces_nf over all rows, in the pull form: block by block the pair loop into
   pfa, then the pull of every particle whose pairs are all done (those below the
   next block's first row), while the block's forces are still in L1.  pov: per-pair
   overlaps or NULL as there; fb is added to as there.  Returns the contacts. */
static double gs_forces_nf_pull(long n, long m, const double* pos, const double* vel,
        const double* prs, const int* row, const int* nbr, const signed char* sh,
        double L, double kn, double etan, int damped, double* pov, double* fb,
        double* pfa, const int* ell, const int* nin, int w)
{
    double nco = 0.0;
    long k, kb, done = 0, upto;
    for (k = 0; k < m; k = kb) {
        kb = k + GS_BLK < m ? k + GS_BLK : m;
        nco += gs_pairs_nf(k, kb, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                           pfa + 2 * k, pov ? pov + k : NULL);
        upto = kb < m ? row[kb] : n;
        if (upto > done) {
            gs_pull(done, upto, ell, nin, w, pfa, fb);
            done = upto;
        }
    }
    if (done < n)
        gs_pull(done, n, ell, nin, w, pfa, fb);
    return nco;
}

/* The one-thread frictionless force pass of a FIRE iteration (gs_forces_nf) with
   FIRE's sums taken as the particles' forces complete: after the pairs up to slot kb,
   every particle below row[kb] has all its pairs (rows are in order and partners lie
   above their row), so its terms are summed while its force is still in L1.  The same
   bits as gs_forces_nf followed by gs_fire_terms.  Returns the contacts; am2 <- max
   |F/m|^2, out[0] = sum F.v, out[1] = sum |F|^2; with spec (not NULL) also the next
   kick formed ahead with step dts (gs_fire_terms_kick_part) into spec, out[2] = its
   sum |v'|^2.
   With ell (not NULL) in the pull form (gs_forces_nf_pull): the pair forces go to pfa
   and each particle's terms are summed right after its pull; the same bits. */
static double gs_forces_nf_fire(long n, long m, const double* pos,
        const double* vel, const double* prs, const int* row, const int* nbr,
        const signed char* sh, double L, double kn, double* pov, double* fb,
        const double* invm, double* am2, double* out, double dts, double* spec,
        double* pfa, const int* ell, const int* nin, int w)
{
    double buf[2 * GS_BLK], nco = 0.0, sp[GS_LANES] = {0.0}, sf[GS_LANES] = {0.0};
    double sv[GS_LANES] = {0.0};
    double a2 = 0.0;
    long k, kb, done = 0, upto;
    for (k = 0; k < m; k = kb) {
        kb = k + GS_BLK < m ? k + GS_BLK : m;
        nco += gs_pairs_nf(k, kb, pos, vel, prs, row, nbr, sh, L, kn, 0.0, 0,
                           ell ? pfa + 2 * k : buf, pov ? pov + k : NULL);
        if (!ell)
            gs_scatter(k, kb, row, nbr, buf, fb, LONG_MAX);
        upto = kb < m ? row[kb] : n;
        if (upto > done) {
            if (ell)
                gs_pull(done, upto, ell, nin, w, pfa, fb);
            a2 = spec ? gs_fire_terms_kick_part(done, upto, fb, vel, invm, sp, sf, a2, dts,
                                                spec, sv)
                      : gs_fire_terms_part(done, upto, fb, vel, invm, sp, sf, a2);
            done = upto;
        }
    }
    if (done < n) {
        if (ell)
            gs_pull(done, n, ell, nin, w, pfa, fb);
        a2 = spec ? gs_fire_terms_kick_part(done, n, fb, vel, invm, sp, sf, a2, dts, spec,
                                            sv)
                  : gs_fire_terms_part(done, n, fb, vel, invm, sp, sf, a2);
    }
    out[0] = gs_lanes_total(sp);
    out[1] = gs_lanes_total(sf);
    if (spec)
        out[2] = gs_lanes_total(sv);
    *am2 = a2;
    return nco;
}

/* v += dt F/m; returns |v|^2 (lane sums as above) */
GS_CLONES static double gs_fire_kick(long n, double dt, double* restrict vel,
        const double* restrict frc, const double* restrict invm)
{
    double sv[GS_LANES] = {0.0};
    long i, l, nb = n - n % GS_LANES;
    for (i = 0; i < nb; i += GS_LANES) {
        #pragma omp simd
        for (l = 0; l < GS_LANES; l++) {
            long q = i + l;
            double vx = vel[2 * q] + dt * frc[2 * q] * invm[q];
            double vy = vel[2 * q + 1] + dt * frc[2 * q + 1] * invm[q];
            vel[2 * q] = vx;
            vel[2 * q + 1] = vy;
            sv[l] += vx * vx + vy * vy;
        }
    }
    for (i = nb; i < n; i++) {
        double vx = vel[2 * i] + dt * frc[2 * i] * invm[i];
        double vy = vel[2 * i + 1] + dt * frc[2 * i + 1] * invm[i];
        vel[2 * i] = vx;
        vel[2 * i + 1] = vy;
        sv[i - nb] += vx * vx + vy * vy;
    }
    return gs_lanes_total(sv);
}

/* FIRE mixing and drift; returns the largest squared displacement since the build.
   The forces are zeroed once read (the next force pass accumulates into them without
   a memset). */
GS_CLONES static double gs_fire_move(long n, double c1, double c2, double dt,
        double* restrict vel, double* restrict frc, double* restrict pos,
        const double* restrict ref)
{
    double m2 = 0.0;
    long i;
    #pragma omp simd reduction(max:m2)
    for (i = 0; i < n; i++) {
        double vx = c1 * vel[2 * i] + c2 * frc[2 * i];
        double vy = c1 * vel[2 * i + 1] + c2 * frc[2 * i + 1];
        frc[2 * i] = 0.0;
        frc[2 * i + 1] = 0.0;
        vel[2 * i] = vx;
        vel[2 * i + 1] = vy;
        double x = pos[2 * i] + dt * vx;
        double y = pos[2 * i + 1] + dt * vy;
        pos[2 * i] = x;
        pos[2 * i + 1] = y;
        double dx = x - ref[2 * i];
        double dy = y - ref[2 * i + 1];
        double d2 = dx * dx + dy * dy;
        m2 = d2 > m2 ? d2 : m2;
    }
    return m2;
}

/* max_i |F_i| / m_i and max_i |v_i| (out[0], out[1]; frictional with fr: also
   R_i |T_i| / I_i and R_i |omega_i|), each norm formed as the scalar loop did, sqrt
   then the product (so the bits of the tolerances derived from them are kept); the
   maxima are exact in any order.  Returns 1 if any norm is NaN. */
GS_CLONES static int gs_max_norms(long n, const double* restrict frc,
        const double* restrict vel, const double* restrict invm, int fr,
        const double* restrict rad, const double* restrict trq,
        const double* restrict invI, const double* restrict omg, double* out)
{
    double am = 0.0, vm = 0.0;
    int bad = 0;
    long i;
    #pragma omp simd reduction(max:am, vm) reduction(|:bad)
    for (i = 0; i < n; i++) {
        double fx = frc[2 * i], fy = frc[2 * i + 1], ux = vel[2 * i], uy = vel[2 * i + 1];
        double a = sqrt(fx * fx + fy * fy) * invm[i];
        double v = sqrt(ux * ux + uy * uy);
        bad |= (a != a) | (v != v);
        am = a > am ? a : am;
        vm = v > vm ? v : vm;
    }
    if (fr) {
        #pragma omp simd reduction(max:am, vm) reduction(|:bad)
        for (i = 0; i < n; i++) {
            double a = rad[i] * fabs(trq[i]) * invI[i];
            double v = rad[i] * fabs(omg[i]);
            bad |= (a != a) | (v != v);
            am = a > am ? a : am;
            vm = v > vm ? v : vm;
        }
    }
    out[0] = am;
    out[1] = vm;
    return bad;
}

/* 1 if every a[0..m-1] is finite (x - x is 0 for finite x, NaN for inf and NaN) */
GS_CLONES static int gs_all_finite(long m, const double* restrict a)
{
    int bad = 0;
    long i;
    #pragma omp simd reduction(|:bad)
    for (i = 0; i < m; i++)
        bad |= !(a[i] - a[i] == 0.0);
    return !bad;
}

#endif /* GRANSTOCH_ENGINE_KERNELS_H */
