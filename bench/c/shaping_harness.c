/* Times a shaped target printed by flatnr.artifacts.codegen.function_unit (shaping_casadi.c,
 * written by bench/codegen_speed.py): prints the nanoseconds per call at t = 0.05 i, i < 256,
 * the fastest of 300 rounds (thread CPU time).  ./bench_shaping check prints the values at
 * t = 0.05 i, i < 16, for comparison with CasADi's.  WIDTH is the target's length. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <string.h>
#include <time.h>
#include "shaping_casadi.h"

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char** argv) {
    double o[WIDTH], t = 0.0, best = 1e9, sink = 0.0;
    if (argc > 1 && strcmp(argv[1], "check") == 0) {
        for (int i = 0; i < 16; ++i) {
            t = 0.05 * i;
            shaping_direct(&t, o);
            for (int j = 0; j < WIDTH; ++j) printf("%.17g ", o[j]);
        }
        printf("\n");
        return 0;
    }
    for (int r = 0; r < 300; ++r) {
        double t0 = now();
        for (int i = 0; i < 256; ++i) {
            t = 0.05 * i;
            shaping_direct(&t, o);
            sink += o[0];
        }
        double e = now() - t0;
        if (e < best) best = e;
    }
    printf("%.6g %g\n", 1e9 * best / 256, sink * 0);
    return 0;
}
