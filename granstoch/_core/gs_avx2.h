/* The engine's hottest loops with AVX2, for x86-64 CPUs without AVX-512 and AMD
   CPUs with it.

   GCC vectorizes the pair loops of engine_kernels.h (gs_pairs_nf_ref, gs_pairs_fr_ref)
   only where it may gather the partners' positions: its AVX-512 clone does, but for
   AVX2 its cost model rejects gathers (slow on AMD Zen), so on a CPU without AVX-512
   the loops ran scalar, one sqrt and one division after the other, with a branch per
   pair: half of an MD step at N = 8192 on an AMD EPYC (Zen 3).  Here the partner data
   is gathered by hand, one 128-bit load of (x, y) per particle and a 4 x 2 transpose,
   and the arithmetic runs four pairs per instruction.  The MD step's fused second
   kick and drift (gs_kick2_drift_to_ref) and the frictional half-step passes
   (gs_kick_drift_fr_ref, gs_unpack_kick2_fr_ref) read the (N, 2) arrays as flat
   doubles, two particles a vector, where the compiler's clones shuffled x and y apart.

   Each is the arithmetic of its reference loop operation for operation (no FMA: the
   target has none; vector sqrt and division are correctly rounded like the scalar
   ones; a non-contact's outputs are +0.0 as there), so the outputs are bit for bit
   those of the reference, which also runs the tail of a range (a pair count not a
   multiple of 4, an odd particle count); tests/test_core.py compares the two byte
   for byte.

   Where the CPU also has AVX-512 (an AMD Zen 4), the frictionless pair loop runs
   eight pairs at a time instead (gs_pairs_nf_x8, below; gs_use_x8), with the same
   bits.

   gs_avx2_ok() says whether this CPU can run these loops (AVX2) and takes them by
   default: without AVX-512F, and on AMD CPUs with it, whose gathers are slow too (on a
   2-core AMD EPYC Zen 4 guest, family 25 model 17, the compiler's AVX-512 clones,
   which gather, ran one-thread MD at N = 8192 1.16x (frictionless), 1.41x (damped)
   and 1.33x (frictional) slower than these loops, FIRE and DampedMD re-relaxations
   1.20x and 1.32x: medians of 5 alternations in one process).  Intel CPUs with
   AVX-512 keep the compiler's clones, which the developers' Xeon ran for every figure
   measured there (these loops were never timed on it).  The callers' entry points in
   engine_kernels.h (gs_pairs_nf, gs_pairs_fr, gs_kick2_drift_to, gs_kick_drift_fr,
   gs_unpack_kick2_fr) dispatch on gs_use_avx2, which the engine sets once at import
   and a test may switch. */
#ifndef GRANSTOCH_GS_AVX2_H
#define GRANSTOCH_GS_AVX2_H

#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__)
#include <immintrin.h>
#include <string.h>
#define GS_HAVE_AVX2 1

/* 1 if this CPU can run these loops (AVX2); 2 if it also takes them by default (no
   AVX-512F, where the compiler's loops run one pair at a time, or an AMD CPU, where
   its AVX-512 loops' gathers are slower than these loops' loads) */
static int gs_avx2_ok(void)
{
    __builtin_cpu_init();
    if (!__builtin_cpu_supports("avx2"))
        return 0;
    if (!__builtin_cpu_supports("avx512f") || __builtin_cpu_is("amd"))
        return 2;
    return 1;
}

#define GS_X4 __attribute__((target("avx2")))

/* (a[2 p], a[2 p + 1]) of the particles p = q[0..3]: x and y as two vectors */
GS_X4 static inline void gs_x4_xy(const double* a, long q0, long q1, long q2, long q3,
                                  __m256d* x, __m256d* y)
{
    __m256d a02 = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(a + 2 * q0)),
                                       _mm_loadu_pd(a + 2 * q2), 1);
    __m256d a13 = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(a + 2 * q1)),
                                       _mm_loadu_pd(a + 2 * q3), 1);
    *x = _mm256_unpacklo_pd(a02, a13);
    *y = _mm256_unpackhi_pd(a02, a13);
}

/* the inverse: x, y of four pairs to the interleaved (x, y) at out[0..7] */
GS_X4 static inline void gs_x4_store_xy(double* out, __m256d x, __m256d y)
{
    __m256d lo = _mm256_unpacklo_pd(x, y);   /* x0 y0 x2 y2 */
    __m256d hi = _mm256_unpackhi_pd(x, y);   /* x1 y1 x3 y3 */
    _mm256_storeu_pd(out, _mm256_permute2f128_pd(lo, hi, 0x20));
    _mm256_storeu_pd(out + 4, _mm256_permute2f128_pd(lo, hi, 0x31));
}

/* interleaved (x, y) at in[0..7] as x and y of four pairs */
GS_X4 static inline void gs_x4_load_xy(const double* in, __m256d* x, __m256d* y)
{
    __m256d a = _mm256_loadu_pd(in), b = _mm256_loadu_pd(in + 4);   /* x0 y0 x1 y1 | x2 y2 x3 y3 */
    __m256d lo = _mm256_permute2f128_pd(a, b, 0x20);                  /* x0 y0 x2 y2 */
    __m256d hi = _mm256_permute2f128_pd(a, b, 0x31);                  /* x1 y1 x3 y3 */
    *x = _mm256_unpacklo_pd(lo, hi);
    *y = _mm256_unpackhi_pd(lo, hi);
}

/* the largest of the four lanes, as a running "t > r ? t : r" from 0 (the reference
   loops' maxima of non-negative terms) */
GS_X4 static inline double gs_x4_hmax(__m256d a)
{
    double t[4], r = 0.0;
    int l;
    _mm256_storeu_pd(t, a);
    for (l = 0; l < 4; l++)
        r = t[l] > r ? t[l] : r;
    return r;
}

/* the partners' image offsets (sh L) of pairs k..k+3: the eight shifts (sx, sy of each
   pair, one byte each) in one 8-byte load; all zero (the four partners in the box, as
   for all but the pairs of the rows at the box's edges: a well-predicted branch) gives
   +0.0, as 0 * L; else they are widened, split into x and y and converted exactly, so
   the products are those of the scalar sh[2 k] * L.  Without the branch (a sign-extend,
   a permute, two converts and two multiplies every four pairs) the loop was slower than
   with the two offset arrays it replaces; with it, paired in alternating processes,
   the same at N = 8192 and 3-7 % faster at large N (less memory traffic) */
GS_X4 static inline void gs_x4_images(const signed char* sh, long k, double L,
                                      __m256d* ox, __m256d* oy)
{
    long long w;
    memcpy(&w, sh + 2 * k, 8);
    if (__builtin_expect(w == 0, 1)) {
        *ox = _mm256_setzero_pd();
        *oy = _mm256_setzero_pd();
        return;
    }
    __m256i s = _mm256_cvtepi8_epi32(_mm_cvtsi64_si128(w));
    s = _mm256_permutevar8x32_epi32(s, _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7));
    __m256d vl = _mm256_set1_pd(L);
    *ox = _mm256_mul_pd(_mm256_cvtepi32_pd(_mm256_castsi256_si128(s)), vl);
    *oy = _mm256_mul_pd(_mm256_cvtepi32_pd(_mm256_extracti128_si256(s, 1)), vl);
}

/* (dx, dy) = x_j + sh[k] L - x_i of pairs k..k+3 (gs_sep, four at a time) and the
   partners' and rows' indices */
#define GS_X4_SEP(k_)                                                                  \
    int i0 = row[k_], i1 = row[k_ + 1], i2 = row[k_ + 2], i3 = row[k_ + 3];            \
    int j0 = nbr[k_], j1 = nbr[k_ + 1], j2 = nbr[k_ + 2], j3 = nbr[k_ + 3];            \
    __m256d xi, yi, xj, yj;                                                            \
    gs_x4_xy(pos, i0, i1, i2, i3, &xi, &yi);                                           \
    gs_x4_xy(pos, j0, j1, j2, j3, &xj, &yj);                                           \
    __m256d ox, oy;                                                                    \
    gs_x4_images(sh, k_, L, &ox, &oy);                                                 \
    __m256d dx = _mm256_sub_pd(_mm256_add_pd(xj, ox), xi);                             \
    __m256d dy = _mm256_sub_pd(_mm256_add_pd(yj, oy), yi);                             \
    __m256d d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy))

/* gs_pairs_nf_ref, four pairs at a time (same arguments, same outputs).  The body is
   formed for each law and for pov wanted or not (gs_pairs_nf_x4 picks one), with the
   indices widened on load and the contacts counted in a vector: with the law tested
   in the loop, int indices doubled and then widened, and a popcount per group, GCC
   kept several loop values on the stack (2-3 % slower, one thread MD at N = 8192) */
GS_X4 static inline __attribute__((always_inline)) double gs_pairs_nf_x4_body(
        long k0, long k1, const double* restrict pos, const double* restrict vel,
        const double* restrict prs, const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        const int damped, double* restrict pf, double* restrict pov)
{
    const __m256d one = _mm256_set1_pd(1.0), vkn = _mm256_set1_pd(kn),
                  veta = _mm256_set1_pd(etan);
    long k, kend = k0 + ((k1 - k0) & ~3L);
    long long cn[4];
    __m256i cnt = _mm256_setzero_si256();
    double junk[4];
    for (k = k0; k < kend; k += 4) {
        long i0 = row[k], i1 = row[k + 1], i2 = row[k + 2], i3 = row[k + 3];
        long j0 = nbr[k], j1 = nbr[k + 1], j2 = nbr[k + 2], j3 = nbr[k + 3];
        __m256d xi, yi, xj, yj, ox, oy;
        gs_x4_xy(pos, i0, i1, i2, i3, &xi, &yi);
        gs_x4_xy(pos, j0, j1, j2, j3, &xj, &yj);
        gs_x4_images(sh, k, L, &ox, &oy);
        __m256d dx = _mm256_sub_pd(_mm256_add_pd(xj, ox), xi);
        __m256d dy = _mm256_sub_pd(_mm256_add_pd(yj, oy), yi);
        __m256d d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
        __m256d rs = _mm256_loadu_pd(prs + k);
        __m256d d = _mm256_sqrt_pd(d2);
        __m256d invd = _mm256_div_pd(one, d);
        __m256d ov = _mm256_sub_pd(rs, d);
        __m256d fn = _mm256_mul_pd(vkn, ov);
        if (damped) {
            __m256d vxi, vyi, vxj, vyj;
            gs_x4_xy(vel, i0, i1, i2, i3, &vxi, &vyi);
            gs_x4_xy(vel, j0, j1, j2, j3, &vxj, &vyj);
            __m256d vn = _mm256_add_pd(_mm256_mul_pd(_mm256_sub_pd(vxj, vxi), dx),
                                       _mm256_mul_pd(_mm256_sub_pd(vyj, vyi), dy));
            fn = _mm256_sub_pd(fn, _mm256_mul_pd(_mm256_mul_pd(veta, vn), invd));
        }
        fn = _mm256_mul_pd(fn, invd);
        __m256d c = _mm256_cmp_pd(d2, _mm256_mul_pd(rs, rs), _CMP_LT_OQ);
        gs_x4_store_xy(pf + 2 * (k - k0), _mm256_and_pd(c, _mm256_mul_pd(fn, dx)),
                       _mm256_and_pd(c, _mm256_mul_pd(fn, dy)));
        if (pov)
            _mm256_storeu_pd(pov + (k - k0), _mm256_and_pd(c, ov));
        cnt = _mm256_sub_epi64(cnt, _mm256_castpd_si256(c));   /* a contact: -1 */
    }
    _mm256_storeu_si256((__m256i*)cn, cnt);
    return (double)(cn[0] + cn[1] + cn[2] + cn[3])
           + gs_pairs_nf_ref(kend, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                             pf + 2 * (kend - k0), pov ? pov + (kend - k0) : junk);
}

/* The frictionless pair loop eight pairs at a time with AVX-512 (an AMD CPU with it,
   where the AVX2 loops are the default: gs_use_x8, set at import).  Zen 4 runs a
   512-bit operation as two 256-bit halves, so the arithmetic costs the same per pair;
   what it saves is instructions (the AVX2 loop is bound by issuing them, not by its
   square roots and divisions): 8 pairs' positions come in as two 512-bit vectors of
   four (x, y) pairs each, split into x and y by one unpack, which leaves the pairs
   in the lane order 0 4 1 5 2 6 3 7; the per-pair sums and shifts are put in that
   order, and the forces come out of the unpack of (fx, fy) back in pair order.
   Operation for operation the reference loop (correctly rounded vector sqrt and
   division, no FMA; a non-contact's outputs +0.0 through the zero-masked products),
   so the bits are the same.  Pair loop alone at N = 8192 on the Zen 4 guest: 2.87
   against 3.88 ns per particle for the AVX2 loop (a standalone C timing). */
static int gs_use_x8 = 0;

static int gs_x8_ok(void)
{
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq");
}

#define GS_X8 __attribute__((target("avx2,avx512f,avx512dq")))

/* (x, y) of particles q0..q3 as one vector x0 y0 x1 y1 x2 y2 x3 y3 */
GS_X8 static inline __m512d gs_x8_ld4(const double* a, long q0, long q1, long q2, long q3)
{
    __m512d v = _mm512_castpd128_pd512(_mm_loadu_pd(a + 2 * q0));
    v = _mm512_insertf64x2(v, _mm_loadu_pd(a + 2 * q1), 1);
    v = _mm512_insertf64x2(v, _mm_loadu_pd(a + 2 * q2), 2);
    return _mm512_insertf64x2(v, _mm_loadu_pd(a + 2 * q3), 3);
}

/* x and y of particles q[0..7] in the lane order 0 4 1 5 2 6 3 7 */
GS_X8 static inline void gs_x8_xy(const double* a, const int* q, __m512d* x, __m512d* y)
{
    __m512d lo = gs_x8_ld4(a, q[0], q[1], q[2], q[3]);
    __m512d hi = gs_x8_ld4(a, q[4], q[5], q[6], q[7]);
    *x = _mm512_unpacklo_pd(lo, hi);
    *y = _mm512_unpackhi_pd(lo, hi);
}

GS_X8 static inline __attribute__((always_inline)) double gs_pairs_nf_x8_body(
        long k0, long k1, const double* restrict pos, const double* restrict vel,
        const double* restrict prs, const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        const int damped, double* restrict pf, double* restrict pov)
{
    const __m512d one = _mm512_set1_pd(1.0), vkn = _mm512_set1_pd(kn),
                  veta = _mm512_set1_pd(etan), vl = _mm512_set1_pd(L);
    /* pair order -> lane order, and back */
    const __m512i to_lanes = _mm512_setr_epi64(0, 4, 1, 5, 2, 6, 3, 7);
    const __m512i to_pairs = _mm512_setr_epi64(0, 2, 4, 6, 1, 3, 5, 7);
    /* the 16 one-byte shifts (sx, sy of each pair) widened: x then y, lane order */
    const __m512i shifts = _mm512_setr_epi32(0, 8, 2, 10, 4, 12, 6, 14,
                                             1, 9, 3, 11, 5, 13, 7, 15);
    long k, kend = k0 + ((k1 - k0) & ~7L), nco = 0;
    for (k = k0; k < kend; k += 8) {
        __m512d xi, yi, xj, yj, ox, oy;
        gs_x8_xy(pos, row + k, &xi, &yi);
        gs_x8_xy(pos, nbr + k, &xj, &yj);
        long long w0, w1;
        memcpy(&w0, sh + 2 * k, 8);
        memcpy(&w1, sh + 2 * k + 8, 8);
        if (__builtin_expect((w0 | w1) == 0, 1)) {
            ox = _mm512_setzero_pd();
            oy = ox;
        } else {
            __m512i s = _mm512_permutexvar_epi32(shifts, _mm512_cvtepi8_epi32(
                _mm_loadu_si128((const __m128i*)(sh + 2 * k))));
            ox = _mm512_mul_pd(_mm512_cvtepi32_pd(_mm512_castsi512_si256(s)), vl);
            oy = _mm512_mul_pd(_mm512_cvtepi32_pd(_mm512_extracti64x4_epi64(s, 1)), vl);
        }
        __m512d dx = _mm512_sub_pd(_mm512_add_pd(xj, ox), xi);
        __m512d dy = _mm512_sub_pd(_mm512_add_pd(yj, oy), yi);
        __m512d d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
        __m512d rs = _mm512_permutexvar_pd(to_lanes, _mm512_loadu_pd(prs + k));
        __m512d d = _mm512_sqrt_pd(d2);
        __m512d invd = _mm512_div_pd(one, d);
        __m512d ov = _mm512_sub_pd(rs, d);
        __m512d fn = _mm512_mul_pd(vkn, ov);
        if (damped) {
            __m512d vxi, vyi, vxj, vyj;
            gs_x8_xy(vel, row + k, &vxi, &vyi);
            gs_x8_xy(vel, nbr + k, &vxj, &vyj);
            __m512d vn = _mm512_add_pd(_mm512_mul_pd(_mm512_sub_pd(vxj, vxi), dx),
                                       _mm512_mul_pd(_mm512_sub_pd(vyj, vyi), dy));
            fn = _mm512_sub_pd(fn, _mm512_mul_pd(_mm512_mul_pd(veta, vn), invd));
        }
        fn = _mm512_mul_pd(fn, invd);
        __mmask8 c = _mm512_cmp_pd_mask(d2, _mm512_mul_pd(rs, rs), _CMP_LT_OQ);
        __m512d fx = _mm512_maskz_mul_pd(c, fn, dx), fy = _mm512_maskz_mul_pd(c, fn, dy);
        _mm512_storeu_pd(pf + 2 * (k - k0), _mm512_unpacklo_pd(fx, fy));
        _mm512_storeu_pd(pf + 2 * (k - k0) + 8, _mm512_unpackhi_pd(fx, fy));
        if (pov)
            _mm512_storeu_pd(pov + (k - k0),
                             _mm512_permutexvar_pd(to_pairs, _mm512_maskz_mov_pd(c, ov)));
        nco += __builtin_popcount((unsigned)c);
    }
    return (double)nco;
}

GS_X4 static double gs_pairs_nf_x4_only(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict prs,
        const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        int damped, double* restrict pf, double* restrict pov);

/* the eight-pair loop over the multiples of 8, the AVX2 loop over the rest */
GS_X8 static double gs_pairs_nf_x8(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict prs,
        const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        int damped, double* restrict pf, double* restrict pov)
{
    long kend = k0 + ((k1 - k0) & ~7L);
    double nco;
    if (damped)
        nco = gs_pairs_nf_x8_body(k0, kend, pos, vel, prs, row, nbr, sh, L, kn, etan, 1,
                                  pf, pov);
    else if (pov)
        nco = gs_pairs_nf_x8_body(k0, kend, pos, vel, prs, row, nbr, sh, L, kn, etan, 0,
                                  pf, pov);
    else
        nco = gs_pairs_nf_x8_body(k0, kend, pos, vel, prs, row, nbr, sh, L, kn, etan, 0,
                                  pf, NULL);
    if (kend < k1)
        nco += gs_pairs_nf_x4_only(kend, k1, pos, vel, prs, row, nbr, sh, L, kn, etan,
                                   damped, pf + 2 * (kend - k0),
                                   pov ? pov + (kend - k0) : NULL);
    return nco;
}

GS_X4 static double gs_pairs_nf_x4_only(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict prs,
        const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        int damped, double* restrict pf, double* restrict pov)
{
    if (damped)
        return gs_pairs_nf_x4_body(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, 1,
                                   pf, pov);
    if (pov)
        return gs_pairs_nf_x4_body(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, 0,
                                   pf, pov);
    return gs_pairs_nf_x4_body(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, 0, pf,
                               NULL);
}

/* gs_pairs_nf_x4: the eight-pair loop where gs_use_x8, else the four-pair one */
GS_X4 static double gs_pairs_nf_x4(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict prs,
        const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        int damped, double* restrict pf, double* restrict pov)
{
    if (gs_use_x8)
        return gs_pairs_nf_x8(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                              pf, pov);
    return gs_pairs_nf_x4_only(k0, k1, pos, vel, prs, row, nbr, sh, L, kn, etan, damped,
                               pf, pov);
}

/* gs_pairs_fr_ref, four pairs at a time (same arguments, same outputs), in chunks of
   GS_X4_CH pairs and two passes per chunk: the first gathers the positions and takes
   the sqrt and division of every group (the unit vector, the overlap and the contact
   mask into an L1 scratch), the second the rest.  In one pass the loop body was long
   enough (~200 instructions) that the out-of-order window held little more than one
   group, so each group waited out the latency of its sqrt and division in turn; the
   first pass's groups are independent and short, so they run at the divider's
   throughput.  Same operations, same bits. */
#define GS_X4_CH 128
GS_X4 static double gs_pairs_fr_x4(long k0, long k1, const double* restrict pos,
        const double* restrict vel, const double* restrict omr,
        const double* restrict prs, const int* restrict row, const int* restrict nbr,
        const signed char* restrict sh, double L, double kn, double etan,
        double kt, double etat, double mu, double dt, double* restrict hist,
        double* restrict pf, double* restrict pfs,
        double* restrict pov, double* restrict pyt)
{
    const __m256d one = _mm256_set1_pd(1.0), vkn = _mm256_set1_pd(kn),
                  veta = _mm256_set1_pd(etan), vkt = _mm256_set1_pd(kt),
                  vetat = _mm256_set1_pd(etat), vmu = _mm256_set1_pd(mu),
                  vdt = _mm256_set1_pd(dt), vikt = _mm256_set1_pd(1.0 / kt),
                  sign = _mm256_set1_pd(-0.0);
    /* per group of four: nx, ny, overlap, contact mask */
    __m256d sc4[4 * (GS_X4_CH / 4)];
    long k, kc, kce, kend = k0 + ((k1 - k0) & ~3L), nco = 0;
    for (kc = k0; kc < kend; kc = kce) {
        kce = kc + GS_X4_CH < kend ? kc + GS_X4_CH : kend;
        __m256d* sg = sc4;
        for (k = kc; k < kce; k += 4, sg += 4) {
            GS_X4_SEP(k);
            __m256d rs = _mm256_loadu_pd(prs + k);
            __m256d c = _mm256_cmp_pd(d2, _mm256_mul_pd(rs, rs), _CMP_LT_OQ);
            __m256d d = _mm256_sqrt_pd(d2);
            __m256d invd = _mm256_div_pd(one, d);
            __m256d ov = _mm256_sub_pd(rs, d);
            sg[0] = _mm256_mul_pd(dx, invd);
            sg[1] = _mm256_mul_pd(dy, invd);
            sg[2] = ov;
            sg[3] = c;
            _mm256_storeu_pd(pov + k, _mm256_and_pd(c, ov));
            nco += __builtin_popcount((unsigned)_mm256_movemask_pd(c));
        }
        sg = sc4;
        for (k = kc; k < kce; k += 4, sg += 4) {
            int i0 = row[k], i1 = row[k + 1], i2 = row[k + 2], i3 = row[k + 3];
            int j0 = nbr[k], j1 = nbr[k + 1], j2 = nbr[k + 2], j3 = nbr[k + 3];
            __m256d nx = sg[0], ny = sg[1], ov = sg[2], c = sg[3];
            __m256d vxi, vyi, vxj, vyj;
            gs_x4_xy(vel, i0, i1, i2, i3, &vxi, &vyi);
            gs_x4_xy(vel, j0, j1, j2, j3, &vxj, &vyj);
            __m256d dvx = _mm256_sub_pd(vxj, vxi);
            __m256d dvy = _mm256_sub_pd(vyj, vyi);
            __m256d vn = _mm256_add_pd(_mm256_mul_pd(dvx, nx), _mm256_mul_pd(dvy, ny));
            __m256d fn = _mm256_sub_pd(_mm256_mul_pd(vkn, ov), _mm256_mul_pd(veta, vn));
            __m256d w = _mm256_add_pd(_mm256_set_pd(omr[i3], omr[i2], omr[i1], omr[i0]),
                                      _mm256_set_pd(omr[j3], omr[j2], omr[j1], omr[j0]));
            __m256d vtx = _mm256_add_pd(_mm256_sub_pd(dvx, _mm256_mul_pd(vn, nx)),
                                        _mm256_mul_pd(w, ny));
            __m256d vty = _mm256_sub_pd(_mm256_sub_pd(dvy, _mm256_mul_pd(vn, ny)),
                                        _mm256_mul_pd(w, nx));
            __m256d hx, hy;
            gs_x4_load_xy(hist + 2 * k, &hx, &hy);
            __m256d hn = _mm256_add_pd(_mm256_mul_pd(hx, nx), _mm256_mul_pd(hy, ny));
            hx = _mm256_add_pd(_mm256_sub_pd(hx, _mm256_mul_pd(hn, nx)),
                               _mm256_mul_pd(vtx, vdt));
            hy = _mm256_add_pd(_mm256_sub_pd(hy, _mm256_mul_pd(hn, ny)),
                               _mm256_mul_pd(vty, vdt));
            /* -(a + b) as a sign flip, as the scalar negation is */
            __m256d ftx = _mm256_xor_pd(sign, _mm256_add_pd(_mm256_mul_pd(vkt, hx),
                                                            _mm256_mul_pd(vetat, vtx)));
            __m256d fty = _mm256_xor_pd(sign, _mm256_add_pd(_mm256_mul_pd(vkt, hy),
                                                            _mm256_mul_pd(vetat, vty)));
            __m256d fm2 = _mm256_add_pd(_mm256_mul_pd(ftx, ftx), _mm256_mul_pd(fty, fty));
            __m256d fcap = _mm256_mul_pd(vmu, _mm256_andnot_pd(sign, fn));
            /* the Coulomb limit only where a contact slides: a lane that is not in
               contact has every output masked to zero below, so the second sqrt and
               division (half of this loop's divider time) are skipped for the groups
               of four where no contact slides, the common case */
            __m256d slide = _mm256_and_pd(c, _mm256_cmp_pd(fm2, _mm256_mul_pd(fcap, fcap),
                                                           _CMP_GT_OQ));
            if (_mm256_movemask_pd(slide)) {
                __m256d sc = _mm256_div_pd(fcap, _mm256_sqrt_pd(fm2));
                __m256d ftx2 = _mm256_mul_pd(ftx, sc);
                __m256d fty2 = _mm256_mul_pd(fty, sc);
                __m256d hx2 = _mm256_mul_pd(_mm256_xor_pd(sign, _mm256_add_pd(ftx2,
                                            _mm256_mul_pd(vetat, vtx))), vikt);
                __m256d hy2 = _mm256_mul_pd(_mm256_xor_pd(sign, _mm256_add_pd(fty2,
                                            _mm256_mul_pd(vetat, vty))), vikt);
                ftx = _mm256_blendv_pd(ftx, ftx2, slide);
                fty = _mm256_blendv_pd(fty, fty2, slide);
                hx = _mm256_blendv_pd(hx, hx2, slide);
                hy = _mm256_blendv_pd(hy, hy2, slide);
            }
            hx = _mm256_and_pd(c, hx);
            hy = _mm256_and_pd(c, hy);
            gs_x4_store_xy(hist + 2 * k, hx, hy);
            gs_x4_store_xy(pf + 2 * (k - k0),
                           _mm256_and_pd(c, _mm256_add_pd(_mm256_mul_pd(fn, nx), ftx)),
                           _mm256_and_pd(c, _mm256_add_pd(_mm256_mul_pd(fn, ny), fty)));
            _mm256_storeu_pd(pfs + (k - k0), _mm256_and_pd(c, _mm256_sub_pd(
                             _mm256_mul_pd(fty, nx), _mm256_mul_pd(ftx, ny))));
            /* |y|^2 of the stored spring: the masked hx, hy give +0 where not touching */
            _mm256_storeu_pd(pyt + k, _mm256_and_pd(c, _mm256_add_pd(
                             _mm256_mul_pd(hx, hx), _mm256_mul_pd(hy, hy))));
        }
    }
    return (double)nco + gs_pairs_fr_ref(kend, k1, pos, vel, omr, prs, row, nbr, sh, L,
                                         kn, etan, kt, etat, mu, dt, hist,
                                         pf + 2 * (kend - k0), pfs + (kend - k0), pov,
                                         pyt);
}
#undef GS_X4_CH
#undef GS_X4_SEP

/* gs_kick2_drift_to_ref (engine_kernels.h) for particles 0..n-1, n even, two particles
   a vector: the (N, 2) arrays are read as flat doubles, so the x and y of a particle
   take the same instructions without the shuffles of a per-particle loop, and the
   squared norms are one horizontal add (ax^2 + ay^2, as the reference forms them).
   Maxima as there (max_pd(new, old) is "new > old ? new : old").  out[0..2] <- max
   |a|^2, max |v|^2, max displacement^2. */
GS_X4 static void gs_kick2_drift_x4(long n, double h, double c2, double dt, double gam,
        double* restrict vel, double* restrict frc, const double* restrict invm,
        const double* pin, double* pout, const double* restrict ref, double* out)
{
    const __m256d vh = _mm256_set1_pd(h), vc2 = _mm256_set1_pd(c2),
                  vdt = _mm256_set1_pd(dt), vgam = _mm256_set1_pd(gam),
                  zero = _mm256_setzero_pd();
    /* av2: (|a_i|^2, |v_i|^2, |a_i+1|^2, |v_i+1|^2) maxima, one hadd for both */
    __m256d av2 = zero, m2 = zero;
    long i;
    for (i = 0; i < n; i += 2) {
        /* (1/m_i, 1/m_i, 1/m_i+1, 1/m_i+1) */
        __m256d m = _mm256_permute4x64_pd(_mm256_castpd128_pd256(_mm_loadu_pd(invm + i)),
                                          0x50);
        __m256d a = _mm256_mul_pd(_mm256_loadu_pd(frc + 2 * i), m);
        _mm256_storeu_pd(frc + 2 * i, zero);
        /* gs_k21: v <- (v + h a) c2 */
        __m256d v = _mm256_mul_pd(_mm256_add_pd(_mm256_loadu_pd(vel + 2 * i),
                                                _mm256_mul_pd(vh, a)), vc2);
        av2 = _mm256_max_pd(_mm256_hadd_pd(_mm256_mul_pd(a, a), _mm256_mul_pd(v, v)), av2);
        /* gs_kd1_to: v <- v + h (a - gam v), x <- x + dt v */
        v = _mm256_add_pd(v, _mm256_mul_pd(vh, _mm256_sub_pd(a, _mm256_mul_pd(vgam, v))));
        __m256d x = _mm256_add_pd(_mm256_loadu_pd(pin + 2 * i), _mm256_mul_pd(vdt, v));
        _mm256_storeu_pd(vel + 2 * i, v);
        _mm256_storeu_pd(pout + 2 * i, x);
        __m256d d = _mm256_sub_pd(x, _mm256_loadu_pd(ref + 2 * i));
        m2 = _mm256_max_pd(_mm256_hadd_pd(_mm256_mul_pd(d, d), _mm256_mul_pd(d, d)), m2);
    }
    {
        double t[4];
        _mm256_storeu_pd(t, av2);
        out[0] = t[2] > t[0] ? t[2] : t[0];
        out[1] = t[3] > t[1] ? t[3] : t[1];
    }
    out[2] = gs_x4_hmax(m2);
}

/* gs_kick_drift_fr_ref for particles 0..n-1, n a multiple of 4: kick and drift two
   particles a vector on the flat (N, 2) arrays, the spin kick and omega R four a
   vector; returns the largest squared displacement since the build */
GS_X4 static double gs_kick_drift_fr_x4(long n, double h, double dt, double gam,
        double* restrict vel, const double* restrict frc, const double* restrict invm,
        double* restrict pos, const double* restrict ref, double* restrict omg,
        const double* restrict trq, const double* restrict invI,
        const double* restrict rad, double* restrict omr)
{
    const __m256d vh = _mm256_set1_pd(h), vdt = _mm256_set1_pd(dt),
                  vgam = _mm256_set1_pd(gam);
    __m256d m2 = _mm256_setzero_pd();
    long i, q;
    for (i = 0; i < n; i += 4) {
        for (q = i; q < i + 4; q += 2) {
            __m256d m = _mm256_permute4x64_pd(
                _mm256_castpd128_pd256(_mm_loadu_pd(invm + q)), 0x50);
            __m256d a = _mm256_mul_pd(_mm256_loadu_pd(frc + 2 * q), m);
            __m256d v = _mm256_loadu_pd(vel + 2 * q);
            v = _mm256_add_pd(v, _mm256_mul_pd(vh, _mm256_sub_pd(a, _mm256_mul_pd(vgam, v))));
            __m256d x = _mm256_add_pd(_mm256_loadu_pd(pos + 2 * q), _mm256_mul_pd(vdt, v));
            _mm256_storeu_pd(vel + 2 * q, v);
            _mm256_storeu_pd(pos + 2 * q, x);
            __m256d d = _mm256_sub_pd(x, _mm256_loadu_pd(ref + 2 * q));
            m2 = _mm256_max_pd(_mm256_hadd_pd(_mm256_mul_pd(d, d), _mm256_mul_pd(d, d)),
                               m2);
        }
        /* gs_sk1: w = omega + h (T / I - gam omega); omr = w R */
        __m256d w = _mm256_loadu_pd(omg + i);
        w = _mm256_add_pd(w, _mm256_mul_pd(vh, _mm256_sub_pd(
                _mm256_mul_pd(_mm256_loadu_pd(trq + i), _mm256_loadu_pd(invI + i)),
                _mm256_mul_pd(vgam, w))));
        _mm256_storeu_pd(omg + i, w);
        _mm256_storeu_pd(omr + i, _mm256_mul_pd(w, _mm256_loadu_pd(rad + i)));
    }
    return gs_x4_hmax(m2);
}

/* gs_unpack_kick2_fr_ref for particles 0..n-1, n a multiple of 4: the (N, 4)
   accumulators of four particles as four vectors, regrouped into (F_x, F_y) of two
   particles and the four f_t . t; out[0], out[1] as there */
GS_X4 static void gs_unpack_kick2_fr_x4(long n, double h, double c2,
        double* restrict f4, const double* restrict rad, double* restrict frc,
        double* restrict trq, double* restrict vel, const double* restrict invm,
        double* restrict omg, const double* restrict invI, double* out)
{
    const __m256d vh = _mm256_set1_pd(h), vc2 = _mm256_set1_pd(c2),
                  zero = _mm256_setzero_pd(), sign = _mm256_set1_pd(-0.0);
    __m256d am2 = zero, vm2 = zero;
    long i;
    for (i = 0; i < n; i += 4) {
        __m256d p0 = _mm256_loadu_pd(f4 + 4 * i), p1 = _mm256_loadu_pd(f4 + 4 * i + 4),
                p2 = _mm256_loadu_pd(f4 + 4 * i + 8), p3 = _mm256_loadu_pd(f4 + 4 * i + 12);
        __m256d fs[2] = {_mm256_permute2f128_pd(p0, p1, 0x20),    /* fx0 fy0 fx1 fy1 */
                         _mm256_permute2f128_pd(p2, p3, 0x20)};
        __m256d st = _mm256_permute4x64_pd(_mm256_unpacklo_pd(
                         _mm256_permute2f128_pd(p0, p1, 0x31),     /* s0 u0 s1 u1 */
                         _mm256_permute2f128_pd(p2, p3, 0x31)),    /* s2 u2 s3 u3 */
                         0xD8);                                    /* s0 s1 s2 s3 */
        int l;
        for (l = 0; l < 4; l++)
            _mm256_storeu_pd(f4 + 4 * i + 4 * l, zero);
        for (l = 0; l < 2; l++) {
            long q = i + 2 * l;
            __m256d m = _mm256_permute4x64_pd(
                _mm256_castpd128_pd256(_mm_loadu_pd(invm + q)), 0x50);
            __m256d f = fs[l];
            _mm256_storeu_pd(frc + 2 * q, f);
            /* gs_k21: v <- (v + h a) c2 */
            __m256d a = _mm256_mul_pd(f, m);
            __m256d v = _mm256_mul_pd(_mm256_add_pd(_mm256_loadu_pd(vel + 2 * q),
                                                    _mm256_mul_pd(vh, a)), vc2);
            _mm256_storeu_pd(vel + 2 * q, v);
            am2 = _mm256_max_pd(_mm256_hadd_pd(_mm256_mul_pd(a, a), _mm256_mul_pd(a, a)),
                                am2);
            vm2 = _mm256_max_pd(_mm256_hadd_pd(_mm256_mul_pd(v, v), _mm256_mul_pd(v, v)),
                                vm2);
        }
        /* T = -(R f_t . t); gs_sk21: w = (omega + h T / I) c2, (R alpha)^2, (R w)^2 */
        __m256d r = _mm256_loadu_pd(rad + i), ii = _mm256_loadu_pd(invI + i);
        __m256d t = _mm256_xor_pd(sign, _mm256_mul_pd(r, st));
        _mm256_storeu_pd(trq + i, t);
        __m256d w = _mm256_mul_pd(_mm256_add_pd(_mm256_loadu_pd(omg + i),
                                  _mm256_mul_pd(_mm256_mul_pd(vh, t), ii)), vc2);
        _mm256_storeu_pd(omg + i, w);
        __m256d rr = _mm256_mul_pd(r, r);
        __m256d b2 = _mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(rr, t), t),
                                                 ii), ii);
        __m256d u2 = _mm256_mul_pd(_mm256_mul_pd(rr, w), w);
        am2 = _mm256_max_pd(b2, am2);
        vm2 = _mm256_max_pd(u2, vm2);
    }
    out[0] = gs_x4_hmax(am2);
    out[1] = gs_x4_hmax(vm2);
}
#else
static int gs_avx2_ok(void) { return 0; }
static int gs_x8_ok(void) { return 0; }
static int gs_use_x8 = 0;
#endif
#endif
