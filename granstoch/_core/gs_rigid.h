/* The rigidity test of a relaxed packing: is the 3-core of its contact graph
   non-empty?  Particles with fewer than 3 contacts (rattlers) are removed, each removal
   lowering its partners' counts, until none is left to remove: O(N + contacts), and
   the same set as repeated sweeps (the k-core is unique).

   The contacts come from the half list in row order (ci ascending, cj > ci), so the
   partners of p as a row are the slice cj[rs[p] .. rs[p + 1]) and only the other side
   needs an index: tk[ts[p] .. ts[p + 1]) are the rows i < p in contact with p. */
#ifndef GRANSTOCH_GS_RIGID_H
#define GRANSTOCH_GS_RIGID_H

/* a removed particle's partner b loses a contact; pushed once it has fewer than 3 */
static inline long gs_peel_partner(int b, int* z, signed char* alive, int* stack, long top)
{
    if (alive[b] && --z[b] < 3) {
        alive[b] = 0;
        stack[top++] = b;
    }
    return top;
}

/* work: rs, ts (n + 1 each), tk (c), z, stack (n each) ints, alive (n) bytes; returns
   1 if a particle survives */
static int gs_rigid_core(long n, long c, const int* ci, const int* cj, int* rs, int* ts,
        int* tk, int* z, int* stack, signed char* alive)
{
    long i, k, top = 0;
    memset(rs, 0, (n + 1) * sizeof(int));
    memset(ts, 0, (n + 1) * sizeof(int));
    for (k = 0; k < c; k++) {
        rs[ci[k] + 1] += 1;
        ts[cj[k] + 1] += 1;
    }
    {
        int a = 0, b = 0;   /* running sums in registers (the compiler cannot tell that rs
                               and ts do not alias) */
        for (i = 1; i <= n; i++) {
            a += rs[i];
            b += ts[i];
            rs[i] = a;
            ts[i] = b;
        }
    }
    /* tk by partner, using z as the fill pointers */
    memcpy(z, ts, n * sizeof(int));
    for (k = 0; k < c; k++)
        tk[z[cj[k]]++] = ci[k];
    for (i = 0; i < n; i++) {
        z[i] = (rs[i + 1] - rs[i]) + (ts[i + 1] - ts[i]);
        alive[i] = z[i] >= 3;
        if (!alive[i])
            stack[top++] = (int)i;
    }
    while (top > 0) {
        int p = stack[--top];
        for (k = rs[p]; k < rs[p + 1]; k++)
            top = gs_peel_partner(cj[k], z, alive, stack, top);
        for (k = ts[p]; k < ts[p + 1]; k++)
            top = gs_peel_partner(tk[k], z, alive, stack, top);
    }
    for (i = 0; i < n; i++)
        if (alive[i])
            return 1;
    return 0;
}

#endif
