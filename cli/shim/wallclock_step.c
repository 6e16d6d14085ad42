/* Steps the wall clock (CLOCK_REALTIME) of a process, and only that clock, by the whole
 * seconds written in the file named by QOLO_WALLCLOCK_OFFSET_FILE (re-read every 100 ms).
 * `qolo up` preloads it into every process of a scenario with a `clock_step` fault: the
 * monotonic clock that all control timing uses must not notice. Test equipment only. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/time.h>
#include <time.h>

typedef int (*clock_gettime_fn)(clockid_t, struct timespec *);

static clock_gettime_fn real_clock_gettime;
static volatile long long offset_s;
static volatile long long next_read_ns;

static void refresh(void) {
    struct timespec m;
    if (!real_clock_gettime) {
        real_clock_gettime = (clock_gettime_fn)dlsym(RTLD_NEXT, "clock_gettime");
        if (!real_clock_gettime) return;
    }
    if (real_clock_gettime(CLOCK_MONOTONIC, &m) != 0) return;
    long long now = (long long)m.tv_sec * 1000000000LL + m.tv_nsec;
    if (now < next_read_ns) return;
    next_read_ns = now + 100000000LL;
    const char *path = getenv("QOLO_WALLCLOCK_OFFSET_FILE");
    if (!path) return;
    FILE *f = fopen(path, "r");
    if (!f) return;
    long long s;
    if (fscanf(f, "%lld", &s) == 1) offset_s = s;
    fclose(f);
}

int clock_gettime(clockid_t clock, struct timespec *ts) {
    refresh();
    if (!real_clock_gettime) return -1;
    int r = real_clock_gettime(clock, ts);
    if (r == 0 && (clock == CLOCK_REALTIME || clock == CLOCK_REALTIME_COARSE)) {
        ts->tv_sec += offset_s;
    }
    return r;
}

int gettimeofday(struct timeval *tv, void *tz) {
    struct timespec ts;
    (void)tz;
    if (clock_gettime(CLOCK_REALTIME, &ts) != 0) return -1;
    if (tv) {
        tv->tv_sec = ts.tv_sec;
        tv->tv_usec = ts.tv_nsec / 1000;
    }
    return 0;
}

time_t time(time_t *t) {
    struct timespec ts;
    if (clock_gettime(CLOCK_REALTIME, &ts) != 0) return (time_t)-1;
    if (t) *t = ts.tv_sec;
    return ts.tv_sec;
}
