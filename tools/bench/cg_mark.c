/* cg_mark.c: callgrind's client requests for tools/count_cosim.py (loaded through ctypes):
 * outside valgrind each is a few no-op instructions. */
#include <valgrind/callgrind.h>

void cg_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void cg_zero(void) { CALLGRIND_ZERO_STATS; }
void cg_dump(const char *reason) { CALLGRIND_DUMP_STATS_AT(reason); }
