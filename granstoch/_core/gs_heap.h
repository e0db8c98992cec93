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
   against 902 ms, 15695 faults.  GRANSTOCH_HEAP_PAD_MIB=0 leaves glibc alone. */
#ifndef GRANSTOCH_GS_HEAP_H
#define GRANSTOCH_GS_HEAP_H
#if defined(__GLIBC__)
#include <malloc.h>
static int gs_keep_heap(long bytes) { return mallopt(M_TOP_PAD, (int)bytes); }
#else
static int gs_keep_heap(long bytes) { (void)bytes; return 0; }
#endif
#endif
