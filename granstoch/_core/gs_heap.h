/* Heap retention for granstoch's engine (glibc only; elsewhere a no-op).

   Every relaxation builds an engine whose buffers (about 3 MB at N = 8192) are freed
   when it ends.  glibc returns freed memory at the top of the heap to the system at
   once, so the next engine touches fresh pages: about 250 page faults, 0.4 ms of a
   5 ms FIRE re-relaxation at N = 8192 on the developers' machine.  M_TOP_PAD keeps
   that much freed heap in the process instead. */
#ifndef GRANSTOCH_GS_HEAP_H
#define GRANSTOCH_GS_HEAP_H
#if defined(__GLIBC__)
#include <malloc.h>
static int gs_keep_heap(long bytes) { return mallopt(M_TOP_PAD, (int)bytes); }
#else
static int gs_keep_heap(long bytes) { (void)bytes; return 0; }
#endif
#endif
