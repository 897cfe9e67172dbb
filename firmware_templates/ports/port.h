/*
 * port.h - what a target port provides to annfw firmware (see docs/cortex-m.md).
 *
 * Generated blocks (ANN, encoder, six-step, PID, ...) are plain C99 and need
 * nothing from a port.  The loop skeleton (loop_400hz.c) and the HIL firmware
 * need this: a periodic tick, a byte link to the host and a way to stop.
 * Implementations: ports/cortex_m/port_cortex_m.c (SysTick + CMSDK UART0 on
 * mps2-an386) and ports/host/port_host.c (nanosleep + stdin/stdout).
 */
#ifndef ANNFW_PORT_H
#define ANNFW_PORT_H

#include <stddef.h>
#include <stdint.h>

#ifndef ANNFW_LOOP_HZ
#define ANNFW_LOOP_HZ 400u
#endif

/* Clocks, FPU, the link; called once before anything else. */
void port_init(void);
/* Start the periodic tick at hz (the 400 Hz control loop). */
void port_tick_start(uint32_t hz);
/* Sleep until the next tick.  Returns the number of ticks since the previous
 * return: 1 when on time, more when the step overran its period. */
uint32_t port_tick_wait(void);
/* Ticks since port_tick_start. */
uint32_t port_ticks(void);
/* Sleep until an interrupt (a received byte, a tick); returns at once when a
 * received byte is already waiting. */
void port_idle(void);
/* Byte link to the host (UART on the chip, stdin/stdout on the host).
 * read: non-blocking, returns the number of bytes copied (0 if none);
 * write: blocking, returns len. */
size_t port_link_read(void *buf, size_t max);
size_t port_link_write(const void *buf, size_t len);
/* Bytes lost because the receive buffer was full (0 on a healthy link). */
uint32_t port_link_overflows(void);
/* Stop: exit the emulator or process with status (on a bare chip: spin). */
void port_exit(int status) __attribute__((noreturn));

/* Provided by the application that uses loop_400hz.c. */
void app_init(void);
/* One control step; return non-zero to leave the loop (batch/test runs). */
int app_step(uint32_t tick);

#endif
