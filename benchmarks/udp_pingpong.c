/* Plain-C UDP round trip on 127.0.0.1 between two processes: the floor of the wall-clock
 * HIL benchmark (benchmarks/bench_hil.py).
 *
 *   udp_pingpong echo PORTFILE            bind 127.0.0.1:0, write the port to PORTFILE, echo
 *                                         every datagram back until a 1-byte datagram comes
 *   udp_pingpong ping PORT RATE_HZ N OUT  N ticks at RATE_HZ on absolute deadlines
 *                                         (clock_nanosleep TIMER_ABSTIME): send a 16-byte
 *                                         "sensor set" (tick number), wait for its echo until
 *                                         the next deadline; write N doubles to OUT: the
 *                                         round-trip time in us, or -1 for a deadline miss
 *                                         (no echo before the next tick; a late echo is
 *                                         discarded, as the target discards a late reply),
 *                                         then N doubles: the wake-up lateness of each tick
 *                                         (us after its deadline)
 *
 * Optional trailing arguments, the pacing of the compiled HIL nodes (hil/compiled.py):
 *   ping ... [CPU SPIN_US]        pin to CPU (-1: no); block until SPIN_US before each
 *                                 deadline, then poll without blocking; after sending, poll
 *                                 for the echo without blocking for up to SPIN_US
 *   echo PORTFILE [CPU RATE_HZ SPIN_US]  pin to CPU; poll without blocking from SPIN_US
 *                                 before to SPIN_US after one period after the last datagram
 * Under SCHED_FIFO (inherited from the parent) both also lock their memory (mlockall).
 *
 * Loopback only, no multicast. Exit status 0 on success, 1 on a system call error.
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void pin_and_lock(int cpu)
{
    if (cpu >= 0) {
        cpu_set_t cs;
        CPU_ZERO(&cs);
        CPU_SET(cpu, &cs);
        if (sched_setaffinity(0, sizeof cs, &cs) != 0) perror("sched_setaffinity");
    }
    if (sched_getscheduler(0) == SCHED_FIFO) (void)mlockall(MCL_CURRENT | MCL_FUTURE);
}

/* block in ppoll on s for at most `rem` seconds (returns at once on data) */
static void block_for(int s, double rem)
{
    struct pollfd p = {s, POLLIN, 0};
    struct timespec to;
    if (rem <= 0) return;
    to.tv_sec = (time_t)rem;
    to.tv_nsec = (long)((rem - (double)to.tv_sec) * 1e9);
    (void)ppoll(&p, 1, &to, NULL);
}

static int die(const char *what)
{
    perror(what);
    return 1;
}

static int echo(const char *portfile, int cpu, double rate, double spin)
{
    double last = -1.0;
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in a, peer;
    socklen_t alen = sizeof a, plen;
    unsigned char buf[64];
    FILE *f;
    if (s < 0) return die("socket");
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    if (bind(s, (struct sockaddr *)&a, sizeof a) != 0) return die("bind");
    if (getsockname(s, (struct sockaddr *)&a, &alen) != 0) return die("getsockname");
    f = fopen(portfile, "w");
    if (f == NULL) return die("fopen");
    fprintf(f, "%d\n", (int)ntohs(a.sin_port));
    fclose(f);
    pin_and_lock(cpu);
    for (;;) {
        ssize_t n;
        plen = sizeof peer;
        if (spin > 0 && rate > 0 && last > 0) {
            const double due = last + 1.0 / rate, t = now_s();
            if (t < due - spin) block_for(s, due - spin - t);
            else if (t >= due + spin) block_for(s, 1e-3);
        }
        n = recvfrom(s, buf, sizeof buf, spin > 0 ? MSG_DONTWAIT : 0,
                     (struct sockaddr *)&peer, &plen);
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
            return die("recvfrom");
        }
        last = now_s();
        if (n == 1) break; /* stop */
        if (sendto(s, buf, (size_t)n, 0, (struct sockaddr *)&peer, plen) < 0) return die("sendto");
    }
    close(s);
    return 0;
}

static void add_ns(struct timespec *t, long long ns)
{
    long long v = (long long)t->tv_nsec + ns;
    long long sec = v / 1000000000LL, rem = v % 1000000000LL;
    if (rem < 0) { /* negative ns (a time before t) */
        rem += 1000000000LL;
        sec -= 1;
    }
    t->tv_sec += (time_t)sec;
    t->tv_nsec = (long)rem;
}

static int ping(int port, double rate, long n, const char *out, int cpu, double spin)
{
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in a;
    struct timespec dl;
    long long period_ns = (long long)(1e9 / rate + 0.5);
    double *lat, *late;
    long k;
    FILE *f;
    if (s < 0) return die("socket");
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons((uint16_t)port);
    if (connect(s, (struct sockaddr *)&a, sizeof a) != 0) return die("connect");
    lat = (double *)calloc((size_t)n, sizeof *lat);
    late = (double *)calloc((size_t)n, sizeof *late);
    if (lat == NULL || late == NULL) return die("calloc");
    pin_and_lock(cpu);
    clock_gettime(CLOCK_MONOTONIC, &dl);
    add_ns(&dl, 5000000LL); /* start 5 ms from now */
    for (k = 0; k < n; ++k) {
        uint64_t msg[2] = {(uint64_t)k, 0u}, got[2];
        struct timespec next = dl;
        double t0, tnext;
        add_ns(&next, period_ns);
        if (spin > 0) {
            const double tdl = (double)dl.tv_sec + 1e-9 * (double)dl.tv_nsec;
            struct timespec early = dl;
            add_ns(&early, -(long long)(spin * 1e9));
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &early, NULL) == EINTR) {
            }
            while (now_s() < tdl) {
            }
        } else {
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &dl, NULL) == EINTR) {
            }
        }
        /* drop late echoes of earlier ticks */
        while (recv(s, got, sizeof got, MSG_DONTWAIT) > 0) {
        }
        t0 = now_s();
        late[k] = 1e6 * (t0 - ((double)dl.tv_sec + 1e-9 * (double)dl.tv_nsec));
        tnext = (double)next.tv_sec + 1e-9 * (double)next.tv_nsec;
        lat[k] = -1.0;
        if (send(s, msg, sizeof msg, 0) < 0) return die("send");
        while (spin > 0 && now_s() < t0 + spin && now_s() < tnext - spin) { /* poll for the echo without blocking */
            ssize_t m = recv(s, got, sizeof got, MSG_DONTWAIT);
            if (m == (ssize_t)sizeof got && got[0] == msg[0]) {
                double t1 = now_s();
                if (t1 <= tnext) lat[k] = 1e6 * (t1 - t0);
                break;
            }
        }
        for (; lat[k] < 0;) {
            struct pollfd p = {s, POLLIN, 0};
            double rem = tnext - now_s();
            struct timespec to;
            int r;
            if (rem < 0) rem = 0;
            to.tv_sec = (time_t)rem;
            to.tv_nsec = (long)((rem - (double)to.tv_sec) * 1e9);
            r = ppoll(&p, 1, &to, NULL); /* blocks until the echo or the next deadline */
            if (r < 0 && errno != EINTR) return die("ppoll");
            if (r > 0) {
                ssize_t m = recv(s, got, sizeof got, MSG_DONTWAIT);
                double t1 = now_s();
                if (m == (ssize_t)sizeof got && got[0] == msg[0]) {
                    if (t1 <= tnext) lat[k] = 1e6 * (t1 - t0);
                    break;
                }
                continue;
            }
            if (now_s() >= tnext) break;
        }
        dl = next;
    }
    {
        unsigned char stop = 0;
        send(s, &stop, 1, 0);
    }
    close(s);
    f = fopen(out, "wb");
    if (f == NULL) return die("fopen");
    if (fwrite(lat, sizeof *lat, (size_t)n, f) != (size_t)n) return die("fwrite");
    if (fwrite(late, sizeof *late, (size_t)n, f) != (size_t)n) return die("fwrite");
    fclose(f);
    free(lat);
    free(late);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "echo") == 0) return echo(argv[2], -1, 0.0, 0.0);
    if (argc == 6 && strcmp(argv[1], "echo") == 0)
        return echo(argv[2], atoi(argv[3]), atof(argv[4]), 1e-6 * atof(argv[5]));
    if (argc == 6 && strcmp(argv[1], "ping") == 0)
        return ping(atoi(argv[2]), atof(argv[3]), atol(argv[4]), argv[5], -1, 0.0);
    if (argc == 8 && strcmp(argv[1], "ping") == 0)
        return ping(atoi(argv[2]), atof(argv[3]), atol(argv[4]), argv[5], atoi(argv[6]),
                    1e-6 * atof(argv[7]));
    fprintf(stderr, "usage: %s echo PORTFILE [CPU RATE_HZ SPIN_US] | "
            "ping PORT RATE_HZ N OUT [CPU SPIN_US]\n", argv[0]);
    return 2;
}
