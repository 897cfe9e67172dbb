/*
 * byte_ring.h - the receive ring of the UART drivers (uart_cmsdk.c, uart_nrf51.c,
 * xcp_sxi_cmsdk.c): one producer, the RX interrupt, and one consumer, the main loop.
 *
 * The buffer's size is a power of two, N bytes hold N - 1; a byte that finds the ring
 * full is dropped and counted.  head is written only by the producer and tail only by
 * the consumer, each with one aligned 32-bit store, so neither side needs a lock.
 */
#ifndef ANNFW_BYTE_RING_H
#define ANNFW_BYTE_RING_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    volatile uint8_t *buf;
    uint32_t mask;                 /* size - 1 */
    volatile uint32_t head;        /* written by the interrupt */
    volatile uint32_t tail;        /* written by the reader */
    volatile uint32_t overflows;   /* bytes dropped (ring full, or counted by the driver) */
} annfw_byte_ring_t;

/* A ring over buf[size] (size a power of two), empty. */
#define ANNFW_BYTE_RING_INIT(buf, size) {(buf), (size) - 1u, 0u, 0u, 0u}

static inline void annfw_ring_reset(annfw_byte_ring_t *r)
{
    r->head = r->tail = 0u;
    r->overflows = 0u;
}

/* The interrupt side: one received byte. */
static inline void annfw_ring_put(annfw_byte_ring_t *r, uint8_t c)
{
    uint32_t head = r->head;
    uint32_t next = (head + 1u) & r->mask;
    if (next == r->tail) {
        r->overflows++; /* ring full: drop */
    } else {
        r->buf[head] = c;
        r->head = next;
    }
}

/* The reader: up to max bytes; returns how many. */
static inline size_t annfw_ring_get(annfw_byte_ring_t *r, uint8_t *p, size_t max)
{
    size_t n = 0;
    while (n < max) {
        uint32_t tail = r->tail;
        if (tail == r->head) {
            break;
        }
        p[n++] = r->buf[tail];
        r->tail = (tail + 1u) & r->mask;
    }
    return n;
}

static inline size_t annfw_ring_count(const annfw_byte_ring_t *r)
{
    return (size_t)((r->head - r->tail) & r->mask);
}

#endif /* ANNFW_BYTE_RING_H */
