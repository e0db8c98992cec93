/* Heap retention for granstoch's engine (glibc only; elsewhere a no-op).

   Every relaxation builds an engine whose buffers (about 3 MB at N = 8192) are freed
   when it ends.  glibc returns freed memory at the top of the heap to the system at
   once, so the next engine touches fresh pages: about 250 page faults, 0.4 ms of a
   5 ms FIRE re-relaxation at N = 8192 on the developers' machine.  M_TOP_PAD keeps
   that much freed heap in the process instead.

   Side effect (glibc): setting M_TOP_PAD also stops glibc from raising its mmap and
   trim thresholds as large blocks are freed, so they stay where they were at import
   (128 KiB unless something raised them before): blocks above that are mapped and
   unmapped each time.  Measured on the same machine, a FIRE re-relaxation after
   dphi = 4e-6 (five calls each, tiled packings): N = 131072 92.7 ms, 7339 faults per
   call, against 97.9 ms, 12021 faults without the pad; N = 2^20 897 ms, 22134 faults,
   against 902 ms, 15695 faults.  GRANSTOCH_HEAP_PAD_MIB=0 leaves glibc alone.

   So with the pad the engine also sets those thresholds itself: blocks up to 32 MiB
   (glibc's largest mmap threshold on 64-bit systems) come from the heap, and freed
   heap is returned to the system only beyond 512 MiB at its top.  An engine's buffers
   (about 45 MB at N = 131072, 400 MB at 2^20, none above 32 MiB but the per-pair
   arrays at 2^20) are then the pages the last engine left, touched already: on the
   2-core AMD EPYC guest, building an engine of a tiled packing (2 threads) took 37 ms
   and 6512 page faults at N = 131072 against 22 ms and none (199 ms and 12885 against
   171 ms and 220 at 2^20), for 10 MB (110 MB) more peak memory.  A MALLOC_MMAP_THRESHOLD_
   or MALLOC_TRIM_THRESHOLD_ of the user's own is left alone (see _keep_heap_at_import). */
#ifndef GRANSTOCH_GS_HEAP_H
#define GRANSTOCH_GS_HEAP_H
#define GS_MMAP_MAX_BYTES (32L << 20)
#define GS_TRIM_BYTES (512L << 20)
#if defined(__GLIBC__)
#include <malloc.h>
static int gs_keep_heap(long bytes) { return mallopt(M_TOP_PAD, (int)bytes); }
/* blocks up to 32 MiB from the heap (mmap), freed heap kept up to 512 MiB (trim);
   1 where glibc took the setting */
static int gs_heap_threshold(int which)
{
    return which == 0 ? mallopt(M_MMAP_THRESHOLD, (int)GS_MMAP_MAX_BYTES)
                      : mallopt(M_TRIM_THRESHOLD, (int)GS_TRIM_BYTES);
}
#else
static int gs_keep_heap(long bytes) { (void)bytes; return 0; }
static int gs_heap_threshold(int which) { (void)which; return 0; }
#endif
#endif
