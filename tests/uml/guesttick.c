// The guest's own stall meter for vcan-test.sh: wakes every 2 ms (CLOCK_MONOTONIC) and writes
// one line per wake-up that came more than THRESHOLD_MS after the one before:
//   REALTIME_S GAP_MS
// REALTIME_S (CLOCK_REALTIME, the clock of python-can's frame stamps and of `date +%s.%N`) is
// when the late wake-up happened, so the stall covered [REALTIME_S - GAP_MS/1000, REALTIME_S].
// A first line "start REALTIME_S" says it ran. Lines are written only at a stall: writes to
// hostfs are slow in the guest. It runs at normal priority on purpose: what it measures is how
// long a process of the guest may wait for the CPU, the guest held by the host or its one CPU
// taken by others (the python drives), which is what the master and the drives suffer too.
//   guesttick FILE [THRESHOLD_MS]        (runs until killed)
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double secs(clockid_t c) {
    struct timespec t;
    clock_gettime(c, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: guesttick FILE [THRESHOLD_MS]\n");
        return 2;
    }
    double threshold_s = (argc > 2 ? atof(argv[2]) : 5.0) * 1e-3;
    FILE *out = fopen(argv[1], "w");
    if (!out) {
        perror(argv[1]);
        return 1;
    }
    fprintf(out, "start %.6f\n", secs(CLOCK_REALTIME));
    fflush(out);
    struct timespec nap = {.tv_sec = 0, .tv_nsec = 2000000};
    double last = secs(CLOCK_MONOTONIC);
    for (;;) {
        nanosleep(&nap, NULL);
        double now = secs(CLOCK_MONOTONIC);
        if (now - last > threshold_s) {
            fprintf(out, "%.6f %.1f\n", secs(CLOCK_REALTIME), (now - last) * 1e3);
            fflush(out);
        }
        last = now;
    }
}
