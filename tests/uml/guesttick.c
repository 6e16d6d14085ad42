// The guest's own stall meter for vcan-test.sh: wakes every 2 ms (CLOCK_MONOTONIC, SCHED_FIFO
// when allowed, so that the guest's own busy processes do not hold it) and writes one line per
// wake-up that came more than THRESHOLD_MS after the one before:
//   REALTIME_S GAP_MS
// REALTIME_S (CLOCK_REALTIME, the clock of python-can's frame stamps and of `date +%s.%N`) is
// when the late wake-up happened, so the stall covered [REALTIME_S - GAP_MS/1000, REALTIME_S].
// A first line "start REALTIME_S" says it ran. Lines are written only at a stall: writes to
// hostfs are slow in the guest.
//   guesttick FILE [THRESHOLD_MS]        (runs until killed)
#include <sched.h>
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
    struct sched_param p = {.sched_priority = 50};
    int fifo = sched_setscheduler(0, SCHED_FIFO, &p) == 0;
    fprintf(out, "start %.6f%s\n", secs(CLOCK_REALTIME), fifo ? "" : " (not SCHED_FIFO)");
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
