/*
 * port_host.c - port.h on a POSIX host, for symmetry with the chip ports.
 *
 * The tick is a monotonic clock and nanosleep; the link is stdin/stdout
 * (non-blocking reads with poll).  A firmware built from loop_400hz.c and this
 * file runs its 400 Hz loop in real time on the PC.
 */
#define _POSIX_C_SOURCE 200112L

#include "port.h"

#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

static struct timespec start;
static uint64_t period_ns;
static uint32_t ticks_seen;
static uint32_t link_overflows;

static uint64_t since_start_ns(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (uint64_t)(now.tv_sec - start.tv_sec) * 1000000000u + (uint64_t)now.tv_nsec -
           (uint64_t)start.tv_nsec;
}

void port_init(void)
{
    clock_gettime(CLOCK_MONOTONIC, &start);
    period_ns = 1000000000u / ANNFW_LOOP_HZ;
}

void port_tick_start(uint32_t hz)
{
    clock_gettime(CLOCK_MONOTONIC, &start);
    period_ns = 1000000000u / (hz ? hz : 1u);
    ticks_seen = 0u;
}

uint32_t port_ticks(void)
{
    return (uint32_t)(since_start_ns() / period_ns);
}

uint32_t port_tick_wait(void)
{
    uint32_t now = port_ticks();
    uint32_t n;
    while (now == ticks_seen) {
        uint64_t next = (uint64_t)(ticks_seen + 1u) * period_ns;
        uint64_t t = since_start_ns();
        if (t < next) {
            struct timespec d;
            d.tv_sec = (time_t)((next - t) / 1000000000u);
            d.tv_nsec = (long)((next - t) % 1000000000u);
            nanosleep(&d, NULL);
        }
        now = port_ticks();
    }
    n = now - ticks_seen;
    ticks_seen = now;
    return n;
}

void port_idle(void)
{
    struct pollfd p;
    uint64_t next = (uint64_t)(port_ticks() + 1u) * period_ns;
    uint64_t t = since_start_ns();
    p.fd = 0;
    p.events = POLLIN;
    p.revents = 0;
    (void)poll(&p, 1, t < next ? (int)((next - t) / 1000000u) + 1 : 0);
}

size_t port_link_read(void *buf, size_t max)
{
    struct pollfd p;
    ssize_t n;
    p.fd = 0;
    p.events = POLLIN;
    p.revents = 0;
    if (max == 0u || poll(&p, 1, 0) <= 0 || !(p.revents & POLLIN)) {
        return 0u;
    }
    n = read(0, buf, max);
    return n > 0 ? (size_t)n : 0u;
}

size_t port_link_write(const void *buf, size_t len)
{
    size_t done = fwrite(buf, 1u, len, stdout);
    fflush(stdout);
    return done;
}

uint32_t port_link_overflows(void)
{
    return link_overflows;
}

void port_exit(int status)
{
    fflush(stdout);
    exit(status);
}
