/*
 * xcp_sxi_unit.c - drives the XCP on SxI framing (firmware_templates/xcp/annfw_xcp_tl.c) from stdin for
 * tests/hil/test_xcp_sxi.py, built with -fsanitize=address,undefined.  The packet processor is replaced
 * by two stubs: annfw_xcp_rx_cto records every packet the framing delivers, annfw_xcp_next_packet
 * returns the packet the test queued, so the framing is checked alone, byte for byte.
 *
 * argv: max_cto.  stdin records: kind u8, len u16 LE, payload:
 *   0 received bytes -> annfw_xcp_sxi_rx         1 the line went idle -> annfw_xcp_sxi_idle
 *   2 cap u16 + a packet: annfw_xcp_sxi_tx frames it into a buffer of cap bytes
 *   3 counters
 * Out per record: the packets delivered (kind 1, len u16, bytes) in order; for 2 the message (kind 2,
 * its length u16, bytes: length 0 when sxi_tx returned 0); for 3 (kind 3) have, rx_msgs, rx_bad,
 * rx_dropped, ctr as u32 LE; then kind 0 len 0.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "annfw_xcp_tl.h"

typedef struct {
    uint8_t pkt[300];
    uint16_t len;
} stub_t;

static stub_t *stub(void)
{
    static stub_t s;
    return &s;
}

static void put(uint8_t kind, const uint8_t *p, size_t n)
{
    uint8_t h[3];
    h[0] = kind;
    h[1] = (uint8_t)(n & 0xFFu);
    h[2] = (uint8_t)(n >> 8);
    fwrite(h, 1, 3, stdout);
    if (n) fwrite(p, 1, n, stdout);
}

void annfw_xcp_rx_cto(annfw_xcp_t *x, const uint8_t *pkt, uint16_t len)
{
    (void)x;
    put(1, pkt, len);
}

uint16_t annfw_xcp_next_packet(annfw_xcp_t *x, uint8_t *dst, uint16_t cap)
{
    stub_t *s = stub();
    uint16_t n = s->len;
    (void)x;
    if (n == 0u || n > cap) return 0;
    memcpy(dst, s->pkt, n);
    s->len = 0;
    return n;
}

static int get(void *p, size_t n)
{
    return fread(p, 1, n, stdin) == n;
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

int main(int argc, char **argv)
{
    static annfw_xcp_sxi_t t;
    static uint8_t in[70000];
    static uint8_t out[1024];
    annfw_xcp_t *x = NULL;   /* the stubs never use it */
    annfw_xcp_sxi_init(&t, (uint8_t)(argc > 1 ? atoi(argv[1]) : 64));
    for (;;) {
        uint8_t h[3];
        uint16_t n;
        if (!get(h, 3)) break;
        n = (uint16_t)(h[1] | (h[2] << 8));
        if (n && !get(in, n)) return 3;
        if (h[0] == 0u) {
            annfw_xcp_sxi_rx(&t, x, in, n);
        } else if (h[0] == 1u) {
            annfw_xcp_sxi_idle(&t, x);
        } else if (h[0] == 2u) {
            uint16_t cap, m;
            if (n < 2u || n - 2u > (uint16_t)sizeof stub()->pkt) return 4;
            cap = (uint16_t)(in[0] | (in[1] << 8));
            if (cap > sizeof out) return 5;
            memcpy(stub()->pkt, in + 2, (size_t)n - 2u);
            stub()->len = (uint16_t)(n - 2u);
            m = annfw_xcp_sxi_tx(&t, x, out, cap);
            stub()->len = 0;
            put(2, out, m);
        } else if (h[0] == 3u) {
            uint8_t c[20];
            put32(c, t.have);
            put32(c + 4, t.rx_msgs);
            put32(c + 8, t.rx_bad);
            put32(c + 12, t.rx_dropped);
            put32(c + 16, t.ctr);
            put(3, c, sizeof c);
        } else {
            return 6;
        }
        put(0, NULL, 0);
        fflush(stdout);
    }
    return 0;
}
