/* The candidate scan of granstoch's neighbour-list build (plain C, plus AVX-512).

   For every particle i, the candidates of the 9 cells around it (ids cid[k], wrapped
   coordinates cx[k], cy[k] and radii cr[k], cell by cell in cell order) are tested
   with the scalar arithmetic
       ddx = (cx + sxl) - xi,  ddy = (cy + syl) - yi,  rc = (ri + cr) + skin,
       hit = j > i and ddx^2 + ddy^2 < rc^2,
   and the hits are appended in candidate order: row i of the half list.  A row of
   three cells away from the box edge is one contiguous range of candidates (sx = 0).
   The flat per-pair form of the force loops is written with each row: prow[k] = i
   (the loops form the partner's image offset sh L from the shifts themselves).

   gs_scan_cells_v4 runs the same tests eight candidates at a time (AVX-512 F, VL, BW:
   masked loads, a compress of the hit ids into the row), so the list is the same,
   slot for slot (no FMA: the build runs with -ffp-contract=off).  About six candidates
   per range at the packings' densities: one masked pass each.  gs_scan_simd_ok() says
   whether this CPU has it; elsewhere (other CPUs, compilers, architectures) the scalar
   scan runs. */
#ifndef GRANSTOCH_GS_BUILD_H
#define GRANSTOCH_GS_BUILD_H

#include "gs_threads.h"

/* one coordinate of a particle outside the box: x - floor(x / L) L, minus L where that
   rounds up to L, and the image count */
static inline void gs_wrap1(double x, double L, double* w, signed char* k)
{
    double kx = floor(x / L);
    x -= kx * L;
    if (x >= L) {
        x -= L;
        kx += 1;
    }
    *w = x;
    *k = (signed char)kx;
}

/* the cell of a coordinate, (long)(x / cs) clamped to [0, nc - 1] */
static inline long gs_cell1(double x, double cs, long nc)
{
    long c = (long)(x / cs);
    c = c >= nc ? nc - 1 : c;
    return c < 0 ? 0 : c;
}

/* The build's wrapped coordinates: x - floor(x / L) L in [0, L) (and the same for y;
   a negative x so small that x / L rounds to -0 stays as it is, as it always did)
   into wpos, the image count floor(x / L) (corrected where the subtraction rounds to L)
   into wrapk; returns the largest radius.  A particle inside the box, 0 <= x / L < 1,
   has floor(x / L) = copysign(0, x / L) (the sign of a zero kept, as floor keeps it):
   that is the vector pass; the few others (key -128 there) take the scalar formula
   after it. */
GS_CLONES static double gs_wrap(long n, const double* restrict pos, double L,
        const double* restrict rad, double* restrict wpos, signed char* restrict wrapk)
{
    double rmax = 0.0;
    long i;
    #pragma omp simd reduction(max:rmax)
    for (i = 0; i < n; i++) {
        double x = pos[2 * i], y = pos[2 * i + 1];
        double qx = x / L, qy = y / L;
        int in = (qx >= 0.0) & (qx < 1.0) & (qy >= 0.0) & (qy < 1.0);
        wpos[2 * i] = x - copysign(0.0, qx) * L;
        wpos[2 * i + 1] = y - copysign(0.0, qy) * L;
        wrapk[2 * i] = in ? 0 : -128;
        wrapk[2 * i + 1] = 0;
        rmax = rad[i] > rmax ? rad[i] : rmax;
    }
    for (i = 0; i < 2 * n; i += 2) {
        if (wrapk[i] == -128) {
            gs_wrap1(pos[i], L, wpos + i, wrapk + i);
            gs_wrap1(pos[i + 1], L, wpos + i + 1, wrapk + i + 1);
        }
    }
    return rmax;
}

/* the build's cell of every wrapped particle, row-major, cells of side cs (nc per
   row): the column (long)(x / cs) clamped to [0, nc - 1], the same for the row */
GS_CLONES static void gs_cell_index(long n, const double* restrict wpos, double cs,
        long nc, int* restrict ccell)
{
    long i;
    #pragma omp simd
    for (i = 0; i < n; i++) {
        ccell[i] = (int)(gs_cell1(wpos[2 * i + 1], cs, nc) * nc
                         + gs_cell1(wpos[2 * i], cs, nc));
    }
}

/* The serpentine cell key of every particle for the spatial order (cell_order):
   c = cy nc + (cy odd ? nc - 1 - cx : cx) with cx = floor(x / box nc) mod nc (the same
   for y).  The vector pass handles the particles inside the box; the few outside
   (unwrapped positions) get key -1 there and the exact integer modulo in a scalar
   pass after it. */
GS_CLONES static void gs_cell_keys(long n, const double* restrict pos, double box, long nc,
        long* restrict key)
{
    double dnc = (double)nc;
    long i;
    /* inside the box 0 <= q < nc, where floor(q) is the truncation (long)q: no floor
       call, so the loop vectorises */
    #pragma omp simd
    for (i = 0; i < n; i++) {
        double qx = pos[2 * i] / box * dnc;
        double qy = pos[2 * i + 1] / box * dnc;
        int in = (qx >= 0.0) & (qx < dnc) & (qy >= 0.0) & (qy < dnc);
        long cx = (long)(in ? qx : 0.0), cy = (long)(in ? qy : 0.0);
        cx = (cy & 1) ? nc - 1 - cx : cx;
        key[i] = in ? cy * nc + cx : -1;
    }
    for (i = 0; i < n; i++) {
        if (key[i] >= 0)
            continue;
        long cx = (long)floor(pos[2 * i] / box * dnc);
        long cy = (long)floor(pos[2 * i + 1] / box * dnc);
        cx = ((cx % nc) + nc) % nc;
        cy = ((cy % nc) + nc) % nc;
        if (cy & 1)
            cx = nc - 1 - cx;
        key[i] = cy * nc + cx;
    }
}

/* the stable counting sort of the keys: perm[slot] = particle; cnt has nc^2 + 1
   zeroed entries */
static void gs_cell_order(long n, const double* pos, double box, long nc, long* key,
        long* cnt, long* perm)
{
    long i, c;
    gs_cell_keys(n, pos, box, nc, key);
    for (i = 0; i < n; i++)
        cnt[key[i] + 1] += 1;
    for (c = 0; c < nc * nc; c++)
        cnt[c + 1] += cnt[c];
    for (i = 0; i < n; i++)
        perm[cnt[key[i]]++] = i;
}

/* list slot c: partner j of row i with image shift (sx, sy) */
static inline void gs_put(long c, long i, long j, int sx, int sy, int* tnbr,
        signed char* tsh, int* prow)
{
    tnbr[c] = (int)j;
    tsh[2 * c] = (signed char)sx;
    tsh[2 * c + 1] = (signed char)sy;
    prow[c] = (int)i;
}

/* one range k0..k1-1 of candidates for particle i, scalar; appends at cnt, returns the
   new count (counting beyond cap without writing, so OVERFLOW can size the list) */
static inline long gs_range_scalar(long i, long k0, long k1, int sx, int sy, double sxl,
        double syl, double xi, double yi, double ri, double skin, const int* cid,
        const double* cx, const double* cy, const double* cr, int* tnbr,
        signed char* tsh, int* prow, long cnt, long cap)
{
    long k;
    if (cnt + (k1 - k0) <= cap) {
        /* branch-free append: every candidate is written at slot cnt, which advances
           only on a hit */
        for (k = k0; k < k1; k++) {
            long j = cid[k];
            double ddx = cx[k] + sxl - xi;
            double ddy = cy[k] + syl - yi;
            double rc = ri + cr[k] + skin;
            int hit = (j > i) & (ddx * ddx + ddy * ddy < rc * rc);
            gs_put(cnt, i, j, sx, sy, tnbr, tsh, prow);
            cnt += hit;
        }
    } else {
        for (k = k0; k < k1; k++) {
            long j = cid[k];
            double ddx = cx[k] + sxl - xi;
            double ddy = cy[k] + syl - yi;
            double rc = ri + cr[k] + skin;
            if (j > i && ddx * ddx + ddy * ddy < rc * rc) {
                if (cnt < cap)
                    gs_put(cnt, i, j, sx, sy, tnbr, tsh, prow);
                cnt += 1;
            }
        }
    }
    return cnt;
}

/* The 9 cells around each particle; RANGE(i, k0, k1, sx, sy, sxl, syl) scans one range
   and updates cnt.  cpk holds the cells' x, y, R as three blocks of n; cell c holds
   slots [chead[c - 1], chead[c]) (0 for c = 0). */
#define GS_SCAN_CELLS_BODY(RANGE)                                                     \
    long n = s->n, i, k0, k1, cnt = 0, cap = s->cap, cxi, cyi, ccx, ccy, c;            \
    int dxc, dyc, sx, sy;                                                              \
    double L = s->L, skin = s->skin, xi, yi, ri, sxl, syl;                             \
    const int* cid = s->cnext;                                                         \
    const double* cx = s->cpk;                                                         \
    const double* cy = s->cpk + n;                                                     \
    const double* cr = s->cpk + 2 * n;                                                 \
    const int* cend = s->chead;                                                        \
    int* prow = s->prow;                                                               \
    for (i = 0; i < n; i++) {                                                          \
        xi = s->wpos[2 * i];                                                           \
        yi = s->wpos[2 * i + 1];                                                       \
        ri = s->rad[i];                                                                \
        c = s->ccell[i];                                                               \
        cyi = c / nc;                                                                  \
        cxi = c - cyi * nc;                                                            \
        tstart[i] = (int)cnt;                                                          \
        for (dyc = -1; dyc < 2; dyc++) {                                               \
            ccy = cyi + dyc;                                                           \
            sy = 0;                                                                    \
            if (ccy < 0) { ccy += nc; sy = -1; }                                       \
            else if (ccy >= nc) { ccy -= nc; sy = 1; }                                 \
            syl = sy * L;                                                              \
            if (cxi >= 1 && cxi <= nc - 2) {                                           \
                c = ccy * nc + cxi - 1;                                                \
                k0 = c > 0 ? cend[c - 1] : 0;                                          \
                k1 = cend[c + 2];                                                      \
                RANGE(i, k0, k1, 0, sy, 0.0, syl);                                     \
            } else {                                                                   \
                for (dxc = -1; dxc < 2; dxc++) {                                       \
                    ccx = cxi + dxc;                                                   \
                    sx = 0;                                                            \
                    if (ccx < 0) { ccx += nc; sx = -1; }                               \
                    else if (ccx >= nc) { ccx -= nc; sx = 1; }                         \
                    sxl = sx * L;                                                      \
                    c = ccy * nc + ccx;                                                \
                    k0 = c > 0 ? cend[c - 1] : 0;                                      \
                    k1 = cend[c];                                                      \
                    RANGE(i, k0, k1, sx, sy, sxl, syl);                                \
                }                                                                      \
            }                                                                          \
        }                                                                              \
    }                                                                                  \
    return cnt;

#define GS_RANGE_SCALAR(i_, k0_, k1_, sx_, sy_, sxl_, syl_)                            \
    cnt = gs_range_scalar(i_, k0_, k1_, sx_, sy_, sxl_, syl_, xi, yi, ri, skin, cid,   \
                          cx, cy, cr, tnbr, tsh, prow, cnt, cap)

/* rows of the half list into tstart, tnbr, tsh (and s->prow, also for a
   frictional build, whose rows go to the second buffers: after an OVERFLOW the flat
   form is that of no list, as the rows of a frictionless build are, until the rebuild
   that always follows); returns the pair count (> cap: the
   list overflowed, nothing beyond cap written) */
static long gs_scan_cells(Sys* s, long nc, int* tstart, int* tnbr, signed char* tsh)
{
    GS_SCAN_CELLS_BODY(GS_RANGE_SCALAR)
}

#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__)
#include <immintrin.h>
#define GS_HAVE_SCAN_V4 1

static int gs_scan_simd_ok(void)
{
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl")
           && __builtin_cpu_supports("avx512bw");
}

/* eight candidates a pass; the hit ids are compressed in a register and stored with
   all eight lanes (so the range takes this path only with 8 slots to spare beyond its
   candidates: cnt + (k1 - k0) + 8 <= cap), the image shift
   (sx, sy) written for eight slots as 16-bit words (little-endian: sx first) */
#define GS_RANGE_V4(i_, k0_, k1_, sx_, sy_, sxl_, syl_)                                \
    if (cnt + (k1_ - k0_) + 8 <= cap) {                                                \
        const __m512d vsxl = _mm512_set1_pd(sxl_), vsyl = _mm512_set1_pd(syl_);        \
        const __m128i pat = _mm_set1_epi16((short)((unsigned char)(sx_)                \
                                          | ((unsigned)(unsigned char)(sy_) << 8)));   \
        long k_;                                                                       \
        k_ = k0_;                                                                      \
        do { /* once even for an empty range (mask 0): no loop branch to mispredict */ \
            long m_ = k1_ - k_;                                                        \
            __mmask8 t_ = m_ >= 8 ? (__mmask8)0xFF                                     \
                          : (__mmask8)((1u << (m_ > 0 ? m_ : 0)) - 1u);                \
            __m512d ddx = _mm512_sub_pd(                                               \
                _mm512_add_pd(_mm512_maskz_loadu_pd(t_, cx + k_), vsxl), vxi);          \
            __m512d ddy = _mm512_sub_pd(                                               \
                _mm512_add_pd(_mm512_maskz_loadu_pd(t_, cy + k_), vsyl), vyi);          \
            __m512d rc = _mm512_add_pd(                                                \
                _mm512_add_pd(vri, _mm512_maskz_loadu_pd(t_, cr + k_)), vskin);         \
            __m512d d2 = _mm512_add_pd(_mm512_mul_pd(ddx, ddx), _mm512_mul_pd(ddy, ddy)); \
            __mmask8 hd = _mm512_mask_cmp_pd_mask(t_, d2, _mm512_mul_pd(rc, rc),       \
                                                  _CMP_LT_OQ);                         \
            __m256i j_ = _mm256_maskz_loadu_epi32(t_, cid + k_);                       \
            __mmask8 h_ = _mm256_mask_cmpgt_epi32_mask(hd, j_, vi);                    \
            _mm256_storeu_si256((__m256i*)(tnbr + cnt),                                \
                                _mm256_maskz_compress_epi32(h_, j_));                  \
            _mm_storeu_si128((__m128i*)(tsh + 2 * cnt), pat);                          \
            _mm256_storeu_si256((__m256i*)(prow + cnt), vi);                           \
            cnt += __builtin_popcount((unsigned)h_);                                   \
            k_ += 8;                                                                   \
        } while (k_ < k1_);                                                            \
    } else {                                                                           \
        GS_RANGE_SCALAR(i_, k0_, k1_, sx_, sy_, sxl_, syl_);                           \
    }

__attribute__((target("avx512f,avx512vl,avx512bw")))
static long gs_scan_cells_v4(Sys* s, long nc, int* tstart, int* tnbr, signed char* tsh)
{
    __m512d vxi, vyi, vri, vskin;
    __m256i vi;
#define GS_RANGE_V4_I(i_, k0_, k1_, sx_, sy_, sxl_, syl_)                              \
    vxi = _mm512_set1_pd(xi); vyi = _mm512_set1_pd(yi); vri = _mm512_set1_pd(ri);     \
    vskin = _mm512_set1_pd(skin); vi = _mm256_set1_epi32((int)(i_));                   \
    GS_RANGE_V4(i_, k0_, k1_, sx_, sy_, sxl_, syl_)
    GS_SCAN_CELLS_BODY(GS_RANGE_V4_I)
#undef GS_RANGE_V4_I
}
#else
static int gs_scan_simd_ok(void) { return 0; }
static long gs_scan_cells_v4(Sys* s, long nc, int* tstart, int* tnbr, signed char* tsh)
{
    return gs_scan_cells(s, nc, tstart, tnbr, tsh);
}
#endif
#endif
