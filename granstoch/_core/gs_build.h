/* The candidate scan of granstoch's neighbour-list build (plain C, plus AVX-512 and
   AVX2).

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
   whether this CPU has it.  gs_scan_cells_v2 runs them four at a time with AVX2 (a
   byte shuffle from a table packs the hit ids), the same list again; elsewhere
   (other CPUs, compilers, architectures) the scalar scan runs. */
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
    long n = s->n, i, k0, k1, cxi, cyi, ccx, ccy, c;                                   \
    int dxc, dyc, sx, sy;                                                              \
    double L = s->L, skin = s->skin, xi, yi, ri, sxl, syl;                             \
    const int* cid = s->cnext;                                                         \
    const double* cx = s->cpk;                                                         \
    const double* cy = s->cpk + n;                                                     \
    const double* cr = s->cpk + 2 * n;                                                 \
    const int* cend = s->chead;                                                        \
    for (i = i0; i < i1; i++) {                                                        \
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

/* rows i0..i1-1 of the half list into tstart, tnbr, tsh and prow, appended from slot
   cnt; returns the slot after the last pair (> cap: the rows overflowed, nothing at
   or beyond slot cap written) */
static long gs_scan_cells(const Sys* s, long nc, long i0, long i1, long cnt, long cap,
        int* tstart, int* tnbr, signed char* tsh, int* prow)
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
static long gs_scan_cells_v4(const Sys* s, long nc, long i0, long i1, long cnt, long cap,
        int* tstart, int* tnbr, signed char* tsh, int* prow)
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
static long gs_scan_cells_v4(const Sys* s, long nc, long i0, long i1, long cnt, long cap,
        int* tstart, int* tnbr, signed char* tsh, int* prow)
{
    return gs_scan_cells(s, nc, i0, i1, cnt, cap, tstart, tnbr, tsh, prow);
}
#endif

#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__)
/* The same tests four candidates at a time with AVX2 (x86-64 CPUs without AVX-512,
   such as AMD Zen 3, where the scalar loop's ~25 instructions per candidate, about
   two thirds of a build's time, were the build's cost: 14 ms at N = 131072).
   Each range runs whole passes of four: the lanes beyond the range read the padding
   of the cell arrays (GS_SCAN_PAD entries) and take partner id 0, so j > i fails
   there; the double tests are the scalar
   ones operation for operation (no FMA, <: ordered), the hit ids are packed to the
   front of a 128-bit register by a byte shuffle from a table (AVX2 has no compress)
   and stored with all four lanes, so a range takes this path only with 4 slots to
   spare beyond its candidates.  The list is the scalar one, slot for slot. */
#define GS_HAVE_SCAN_V2 1
/* entries past the end of cnext and of cpk (each of its three blocks read as one) that a
   pass may read: the two passes of a range at the last cell */
#define GS_SCAN_PAD 8

/* gs_lanes_on + 4 - m: the 32-bit lanes 0..m-1 of a mask set (m = 0..4); the
   64-bit lanes of the same mask are its sign-extension */
static const int gs_lanes_on[8] = {-1, -1, -1, -1, 0, 0, 0, 0};
/* the byte shuffle that packs the 32-bit lanes set in a 4-bit mask to the front */
static unsigned char gs_pack4[16][16] __attribute__((aligned(16)));

/* whether this CPU has AVX2 (and the pack table, filled here, once) */
static int gs_scan_avx2_init(void)
{
    int m, l, q, o;
    __builtin_cpu_init();
    if (!__builtin_cpu_supports("avx2"))
        return 0;
    for (m = 0; m < 16; m++) {
        for (o = 0; o < 16; o++)
            gs_pack4[m][o] = 0x80;
        for (l = 0, o = 0; l < 4; l++)
            if (m >> l & 1)
                for (q = 0; q < 4; q++)
                    gs_pack4[m][o++] = (unsigned char)(4 * l + q);
    }
    return 1;
}

/* one pass: candidates kk..kk+3 of a range ending at kend (the lanes at or beyond kend
   take partner id 0, so j > i fails there; their doubles are whatever follows in the
   arrays, padded for this, and are never used) */
#define GS_PASS_V2(kk, kend)                                                           \
    {                                                                                  \
        long m_ = (kend) - (kk);                                                       \
        m_ = m_ < 0 ? 0 : (m_ < 4 ? m_ : 4);                                            \
        __m128i t_ = _mm_loadu_si128((const __m128i*)(gs_lanes_on + 4 - m_));          \
        __m256d ddx = _mm256_sub_pd(_mm256_add_pd(_mm256_loadu_pd(cx + (kk)), vsxl), vxi); \
        __m256d ddy = _mm256_sub_pd(_mm256_add_pd(_mm256_loadu_pd(cy + (kk)), vsyl), vyi); \
        __m256d rc = _mm256_add_pd(_mm256_add_pd(vri, _mm256_loadu_pd(cr + (kk))), vskin); \
        __m256d d2 = _mm256_add_pd(_mm256_mul_pd(ddx, ddx), _mm256_mul_pd(ddy, ddy));  \
        int hd = _mm256_movemask_pd(_mm256_cmp_pd(d2, _mm256_mul_pd(rc, rc), _CMP_LT_OQ)); \
        __m128i j_ = _mm_and_si128(_mm_loadu_si128((const __m128i*)(cid + (kk))), t_); \
        int h_ = hd & _mm_movemask_ps(_mm_castsi128_ps(_mm_cmpgt_epi32(j_, vi)));       \
        _mm_storeu_si128((__m128i*)(tnbr + cnt),                                       \
                         _mm_shuffle_epi8(j_, _mm_load_si128((const __m128i*)gs_pack4[h_]))); \
        memcpy(tsh + 2 * cnt, &pat, 8);                                                \
        _mm_storeu_si128((__m128i*)(prow + cnt), vi);                                  \
        cnt += __builtin_popcount((unsigned)h_);                                       \
    }

/* a range: two passes whatever its length (most ranges hold 3 to 8 candidates: no
   loop branch to mispredict there), then passes of four for the rest */
#define GS_RANGE_V2(i_, k0_, k1_, sx_, sy_, sxl_, syl_)                                \
    if (cnt + (k1_ - k0_) + 4 <= cap) {                                                \
        const __m256d vsxl = _mm256_set1_pd(sxl_), vsyl = _mm256_set1_pd(syl_);        \
        /* the image shift (sx, sy) of four slots, as four 16-bit words (sx first) */   \
        const unsigned long long pat = 0x0001000100010001ULL                          \
            * (unsigned)((unsigned char)(sx_) | ((unsigned)(unsigned char)(sy_) << 8)); \
        long k_ = k0_;                                                                 \
        GS_PASS_V2(k_, k1_)                                                            \
        GS_PASS_V2(k_ + 4, k1_)                                                        \
        for (k_ += 8; k_ < k1_; k_ += 4)                                               \
            GS_PASS_V2(k_, k1_)                                                        \
    } else {                                                                           \
        GS_RANGE_SCALAR(i_, k0_, k1_, sx_, sy_, sxl_, syl_);                           \
    }

__attribute__((target("avx2")))
static long gs_scan_cells_v2(const Sys* s, long nc, long i0, long i1, long cnt, long cap,
        int* tstart, int* tnbr, signed char* tsh, int* prow)
{
    __m256d vxi, vyi, vri, vskin;
    __m128i vi;
#define GS_RANGE_V2_I(i_, k0_, k1_, sx_, sy_, sxl_, syl_)                              \
    vxi = _mm256_set1_pd(xi); vyi = _mm256_set1_pd(yi); vri = _mm256_set1_pd(ri);     \
    vskin = _mm256_set1_pd(skin); vi = _mm_set1_epi32((int)(i_));                      \
    GS_RANGE_V2(i_, k0_, k1_, sx_, sy_, sxl_, syl_)
    GS_SCAN_CELLS_BODY(GS_RANGE_V2_I)
#undef GS_RANGE_V2_I
}
#else
static int gs_scan_avx2_init(void) { return 0; }
static long gs_scan_cells_v2(const Sys* s, long nc, long i0, long i1, long cnt, long cap,
        int* tstart, int* tnbr, signed char* tsh, int* prow)
{
    return gs_scan_cells(s, nc, i0, i1, cnt, cap, tstart, tnbr, tsh, prow);
}
#endif

/* the candidate scan in force: 0 the scalar loop, 1 gs_scan_cells_v4 (AVX-512), 2
   gs_scan_cells_v2 (AVX2); set at import to the widest this CPU has (the simd_scan
   hook of _engine.pyx) */
static int gs_simd_scan = 0;

static inline long gs_scan_rows(const Sys* s, long nc, long i0, long i1, long cnt,
        long cap, int* tstart, int* tnbr, signed char* tsh, int* prow)
{
    if (gs_simd_scan == 1)
        return gs_scan_cells_v4(s, nc, i0, i1, cnt, cap, tstart, tnbr, tsh, prow);
    if (gs_simd_scan == 2)
        return gs_scan_cells_v2(s, nc, i0, i1, cnt, cap, tstart, tnbr, tsh, prow);
    return gs_scan_cells(s, nc, i0, i1, cnt, cap, tstart, tnbr, tsh, prow);
}

/* a box of fewer than 3 cells a side: every pair, every one of the 9 images, into the
   rows tstart, tnbr, tsh and prow; returns the pair count (as gs_scan_cells) */
static long gs_scan_all(const Sys* s, int* tstart, int* tnbr, signed char* tsh)
{
    long n = s->n, i, j, cnt = 0;
    int sx, sy;
    double L = s->L;
    for (i = 0; i < n; i++) {
        double xi = s->wpos[2 * i], yi = s->wpos[2 * i + 1], ri = s->rad[i];
        tstart[i] = (int)cnt;
        for (j = i + 1; j < n; j++) {
            double rc = ri + s->rad[j] + s->skin;
            for (sy = -1; sy < 2; sy++)
                for (sx = -1; sx < 2; sx++) {
                    double ddx = s->wpos[2 * j] + sx * L - xi;
                    double ddy = s->wpos[2 * j + 1] + sy * L - yi;
                    if (ddx * ddx + ddy * ddy < rc * rc) {
                        if (cnt < s->cap)
                            gs_put(cnt, i, j, sx, sy, tnbr, tsh, s->prow);
                        cnt += 1;
                    }
                }
        }
    }
    return cnt;
}

/* a barrier of a team's build; none for one thread (bar NULL) */
static inline void gs_bsync(gs_bar* bar, int* ls)
{
    if (bar)
        gs_bar_wait(bar, ls);
}

/* The stable counting sort of the particles into their cells (ascending ids within a
   cell, so the rows list their candidates in the order of the former linked list):
   cell c holds slots [chead[c - 1], chead[c]) (0 for c = 0) of cnext (ids) and of
   cpk's x, y, R (three blocks of n).  By a team: thread t owns the cells
   nc^2 t / nt .. nc^2 (t + 1) / nt - 1 and, reading every particle's cell, counts,
   places and copies the particles of its own cells only (their slots follow those of
   the cells of threads 0..t-1), so every thread writes only its own entries of chead
   and slots of cnext and cpk; one barrier (the thread totals) inside. */
static void gs_cell_sort(Sys* s, long nc, int t, int nt, gs_bar* bar, int* ls,
                         gs_bshare* bs)
{
    long n = s->n, i, c, a, run = 0, nc2 = nc * nc;
    long c0 = nc2 * t / nt, c1 = nc2 * (t + 1) / nt;
    int u;
    const int* cc = s->ccell;
    int* head = s->chead;
    for (c = c0; c < c1; c++)
        head[c] = 0;
    for (i = 0; i < n; i++) {
        c = cc[i];
        if (c >= c0 && c < c1)
            head[c] += 1;
    }
    for (c = c0; c < c1; c++)
        run += head[c];
    bs->ccnt[t] = run;
    gs_bsync(bar, ls);
    run = 0;
    for (u = 0; u < t; u++)
        run += bs->ccnt[u];
    /* the first slot of each own cell */
    for (c = c0; c < c1; c++) {
        a = head[c];
        head[c] = (int)run;
        run += a;
    }
    if (t == nt - 1)
        head[nc2] = (int)n;
    for (i = 0; i < n; i++) {
        c = cc[i];
        if (c >= c0 && c < c1) {
            a = head[c];
            head[c] = (int)(a + 1);
            s->cnext[a] = (int)i;
            s->cpk[a] = s->wpos[2 * i];
            s->cpk[n + a] = s->wpos[2 * i + 1];
            s->cpk[2 * n + a] = s->rad[i];
        }
    }
    /* now cell c ends at chead[c] and starts at chead[c - 1] (0 for c = 0) */
}

/* Frictional builds: carry the springs of rows p0..p1-1 (new rows in the second
   buffers): the old pair (i, j, sh_old) in the old coordinates is the new pair
   (i, j, sh_old + k_j - k_i) after this wrap.  Reads only the old rows of the same
   particles. */
static void gs_carry_springs(Sys* s, long p0, long p1)
{
    long i, a, b;
    for (i = p0; i < p1; i++) {
        for (a = s->start2[i]; a < s->start2[i + 1]; a++) {
            int j = s->nbr2[a];
            s->hist2[2 * a] = 0.0;
            s->hist2[2 * a + 1] = 0.0;
            for (b = s->start[i]; b < s->start[i + 1]; b++) {
                if (s->nbr[b] == j && (s->hist[2 * b] != 0.0 || s->hist[2 * b + 1] != 0.0)) {
                    int jsx = s->sh[2 * b] + s->wrapk[2 * j] - s->wrapk[2 * i];
                    int jsy = s->sh[2 * b + 1] + s->wrapk[2 * j + 1] - s->wrapk[2 * i + 1];
                    if (jsx == s->sh2[2 * a] && jsy == s->sh2[2 * a + 1]) {
                        s->hist2[2 * a] = s->hist[2 * b];
                        s->hist2[2 * a + 1] = s->hist[2 * b + 1];
                        break;
                    }
                }
            }
        }
    }
}

/* test hook: the part of their share of the scratch the threads t > 0 of a team build
   get (1: all; less forces the rescan of rows that overflow it) */
static double gs_build_scratch = 1.0;
/* builds run by a team of two or more (thread 0 counts them), for tests */
static long gs_build_team_n = 0;

/* The neighbour-list build (status GS_ST_OK or 2, OVERFLOW, with s->need set) of the
   positions pos (wrapped in place on success), by thread t of a team of nt over its
   particles p0..p1-1 (every particle in one thread's range; one thread: t = 0,
   nt = 1, 0..n, bar NULL).  The list is the serial one, slot for slot, for every team
   and split:
     1. each thread wraps its particles (largest radius: the maximum of the threads')
        and finds their cells, then sorts the particles of its share of the cells
        into them (gs_cell_sort);
     2. each thread scans its particles' rows: thread 0 into the list itself, thread
        t > 0 into its slice of the scratch (tk, xk, bsh: partners, rows, shifts),
        sized by its share of the particles after thread 0's;
     3. the rows of thread t start after those of threads 0..t-1: it copies its rows
        there (or, where they did not fit its slice, scans them again in place) and
        shifts their row starts;
     4. its particles' springs (frictional);
     5. thread 0 the transposed list (teams) and the totals, the others (or the one
        thread) the positions, reference positions and per-pair radii of all.
   The counts the threads share make every thread take the same decisions (OVERFLOW
   included).  Thread 0 adds the build's seconds to s->tbuild.  A team's caller
   passes a barrier after the call before anyone reads the list. */
static int gs_list_build(Sys* s, double* pos, int t, int nt, long p0, long p1,
                         gs_bar* bar, int* ls, gs_bshare* bs)
{
    long n = s->n, nc, tot = 0, off = 0, i, k, k0, k1;
    int u, fr = s->frictional;
    double L = s->L, rmax, t0 = t == 0 ? gs_now() : 0.0;
    int* tstart = fr ? s->start2 : s->start;
    int* tnbr = fr ? s->nbr2 : s->nbr;
    signed char* tsh = fr ? s->sh2 : s->sh;
    /* 1. wrapped coordinates into scratch (pos itself is only touched on success) */
    bs->p0[t] = p0;
    bs->rmax[t] = gs_wrap(p1 - p0, pos + 2 * p0, L, s->rad + p0, s->wpos + 2 * p0,
                          s->wrapk + 2 * p0);
    gs_bsync(bar, ls);
    rmax = bs->rmax[0];
    for (u = 1; u < nt; u++)
        rmax = bs->rmax[u] > rmax ? bs->rmax[u] : rmax;
    nc = (long)floor(L / (2.0 * rmax + s->skin));
    while (nc * nc + 1 > s->ccap)
        nc -= 1;
    if (nc < 3) {
        /* a tiny box (a few particles): thread 0 alone, the others wait at the
           caller's barrier */
        if (t != 0)
            return GS_ST_OK;    /* the status is thread 0's (broadcast by the caller) */
        tot = gs_scan_all(s, tstart, tnbr, tsh);
        tstart[n] = (int)tot;
        if (tot > s->cap) {
            s->need = tot;
            s->tbuild += gs_now() - t0;
            return 2;
        }
        for (i = 0; i < n; i++)
            for (k = tstart[i]; k < tstart[i + 1]; k++)
                s->prow[k] = (int)i;
        p0 = 0;
        p1 = n;
        nt = 1;
        bar = NULL;
    } else {
        double cs = L / nc;
        long c1 = 0, e1 = 0;
        gs_cell_index(p1 - p0, s->wpos + 2 * p0, cs, nc, s->ccell + p0);
        gs_bsync(bar, ls);
        gs_cell_sort(s, nc, t, nt, bar, ls, bs);
        gs_bsync(bar, ls);
        /* 2. the candidate scan: pairs j > i within R_i + R_j + skin */
        if (t == 0) {
            bs->cnt[0] = gs_scan_rows(s, nc, p0, p1, 0, s->cap, tstart, tnbr, tsh,
                                      s->prow);
        } else if (p1 > p0) {
            /* thread t's slice of the scratch, c1..e1-1: its share of the particles
               from the first of thread 1 on (n > p0[1] here) */
            double q = (double)bs->p0[1], w = (double)s->cap * gs_build_scratch;
            c1 = (long)(w * ((double)p0 - q) / ((double)n - q));
            e1 = (long)(w * ((double)p1 - q) / ((double)n - q));
            bs->cnt[t] = gs_scan_rows(s, nc, p0, p1, c1, e1, tstart, s->tk, s->bsh,
                                      s->xk) - c1;
        } else {
            bs->cnt[t] = 0;     /* an empty range */
        }
        gs_bsync(bar, ls);
        for (u = 0; u < nt; u++) {
            if (u < t)
                off += bs->cnt[u];
            tot += bs->cnt[u];
        }
        if (tot > s->cap) {
            /* every thread sees the same counts: all return OVERFLOW */
            if (t == 0) {
                tstart[n] = (int)tot;
                s->need = tot;
                s->tbuild += gs_now() - t0;
            }
            return 2;
        }
        /* 3. thread t's rows to their place, after those of the threads before it */
        if (t > 0) {
            long m = bs->cnt[t];
            if (c1 + m <= e1) {
                memcpy(tnbr + off, s->tk + c1, m * sizeof(int));
                memcpy(s->prow + off, s->xk + c1, m * sizeof(int));
                memcpy(tsh + 2 * off, s->bsh + 2 * c1, 2 * m);
                for (i = p0; i < p1; i++)
                    tstart[i] += (int)(off - c1);
            } else {
                /* they did not fit the slice: scan them again, in place (the slots
                   off .. off + m - 1 are exactly theirs) */
                gs_scan_rows(s, nc, p0, p1, off, off + m, tstart, tnbr, tsh, s->prow);
            }
        } else {
            tstart[n] = (int)tot;
        }
        gs_bsync(bar, ls);
    }
    /* 4. this thread's particles' springs (frictional) */
    k0 = tstart[p0];
    k1 = tstart[p1];
    if (fr) {
        gs_carry_springs(s, p0, p1);
        /* every thread's carry has read the old rows it needs */
        gs_bsync(bar, ls);
        memcpy(s->start + p0, s->start2 + p0, (p1 - p0) * sizeof(int));
        if (t == nt - 1)
            s->start[n] = s->start2[n];
        memcpy(s->nbr + k0, s->nbr2 + k0, (k1 - k0) * sizeof(int));
        memcpy(s->sh + 2 * k0, s->sh2 + 2 * k0, 2 * (k1 - k0));
        memcpy(s->hist + 2 * k0, s->hist2 + 2 * k0, 2 * (k1 - k0) * sizeof(double));
        /* the transpose below reads every thread's rows */
        gs_bsync(bar, ls);
    }
    /* 5. positions, reference positions and per-pair radii; in a team thread 0 forms
       the transposed list meanwhile (from which the team collects its incoming pairs;
       serial, 1.6 ms at N = 131072, which the other thread spent waiting when both
       first wrote their own particles' share, 0.7 ms) and the others share the whole
       of step 5, by particles and by pairs */
    if (nt > 1 && t == 0) {
        gs_transpose(n, tot, s->nbr, s->tstart, s->tk, s->tfill);
    } else {
        long q0 = 0, q1 = n, a0 = 0, a1 = tot;
        if (nt > 1) {
            q0 = n * (t - 1) / (nt - 1);
            q1 = n * t / (nt - 1);
            a0 = tot * (t - 1) / (nt - 1);
            a1 = tot * t / (nt - 1);
        }
        memcpy(pos + 2 * q0, s->wpos + 2 * q0, 2 * (q1 - q0) * sizeof(double));
        memcpy(s->ref + 2 * q0, s->wpos + 2 * q0, 2 * (q1 - q0) * sizeof(double));
        gs_pair_radii(a1 - a0, s->prow + a0, s->nbr + a0, s->rad, s->prs + a0);
        if (nt == 1 && s->nthr > 1)
            /* a team's engine building on one thread */
            gs_transpose(n, tot, s->nbr, s->tstart, s->tk, s->tfill);
    }
    if (t == 0) {
        s->rmax_ref = rmax;
        s->rmax_cur = rmax;
        s->npairs = tot;
        s->ell_state = 0;
        if (s->ell || s->ellt) {
            /* the pull form's +0.0 pair after the last (engine_kernels.h) */
            s->pfa[2 * tot] = 0.0;
            s->pfa[2 * tot + 1] = 0.0;
        }
        s->nbuilds += 1;
        if (nt > 1)
            gs_build_team_n += 1;
        s->tbuild += gs_now() - t0;
    }
    return GS_ST_OK;
}

/* below this many particles a standalone build runs on one thread: on the 2-core AMD
   EPYC guest a build of N = 8192 took 0.64 ms either way (the team's start-up eats its
   gain), at 32768 2.52 ms against 1.59 on two threads */
#define GS_BUILD_TEAM_MIN 16384

/* A list build outside the blocks (engine set-up, set_state, after OVERFLOW): with the
   engine's team where it may run here and is not measured slower than one thread
   (any "fixed" policy: team), else on one thread; ``pre`` first, on thread 0 (the
   overlap sums of the old list).  Status as gs_list_build. */
int gs_build_now(Sys* s, gs_build_fn pre, int fixed)
{
    gs_bshare bs;
    int slower = (s->est1[0] > 0.0 && s->estT[0] > s->est1[0])
                 || (s->est1[1] > 0.0 && s->estT[1] > s->est1[1]);
    if (s->nthr > 1 && !s->serial_only && s->n >= GS_BUILD_TEAM_MIN && gs_team_here(s)
            && (fixed || !slower)) {
        gs_bar bar;
        int out = GS_ST_OK;
        memset(&bar, 0, sizeof bar);
        #pragma omp parallel num_threads(s->nthr)
        {
            int t = gs_tid(), nt = gs_nteam(), ls = 0, r;
            long p0 = s->n * t / nt, p1 = s->n * (t + 1) / nt;
            __atomic_store_n(&bar.n, nt, __ATOMIC_RELAXED);
            if (t == 0)
                pre(s);
            r = gs_list_build(s, s->pos, t, nt, p0, p1, &bar, &ls, &bs);
            if (t == 0)
                out = r;
        }
        return out;
    }
    pre(s);
    return gs_list_build(s, s->pos, 0, 1, 0, s->n, NULL, NULL, &bs);
}
#endif
