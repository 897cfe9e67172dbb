/*
 * xcp_unit.c - drives the XCP packet processor (firmware_templates/xcp/annfw_xcp.c) from stdin for
 * tests/hil/test_xcp_c.py, built with -fsanitize=address,undefined.
 *
 * argv: max_cto max_dto.  stdin records: kind u8, len u16 LE, payload:
 *   0 CTO packet -> annfw_xcp_rx_cto, then every packet out        3 event: ev u8, t u32
 *   2 drain: every packet out                                       4 ram: off u16, bytes (ext 0)
 * Out: each packet as len u16 LE + bytes, then 0 0 after each drain.
 * Segments: ext 0 a 256-byte RAM (read only); ext 1 a 32-byte calibration page of 8 int32 in
 * [-1000, 1000] (whole aligned values only, all or nothing); ext 2 a 600-byte ROM; ext 3 (read only)
 * the number of ext 1 write calls, u32.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "annfw_xcp.h"

typedef struct {
    uint8_t ram[256];
    uint8_t cal[32];
    uint8_t rom[600];
    uint8_t calls[4];
} mem_t;

static int cal_write(void *ctx, uint32_t off, const uint8_t *src, uint32_t len)
{
    mem_t *m = (mem_t *)ctx;
    uint32_t i, n;
    if (off % 4u != 0u || len % 4u != 0u) return ANNFW_XCP_ERR_OUT_OF_RANGE;
    for (i = 0; i < len; i += 4u) {
        int32_t v;
        memcpy(&v, src + i, 4);
        if (v < -1000 || v > 1000) return ANNFW_XCP_ERR_OUT_OF_RANGE;
    }
    memcpy(m->cal + off, src, len);
    memcpy(&n, m->calls, 4);
    n++;
    memcpy(m->calls, &n, 4);
    return 0;
}

static uint32_t clock_us(void *ctx)
{
    (void)ctx;
    return 0x12345678u;
}

static int get(void *p, size_t n)
{
    return fread(p, 1, n, stdin) == n;
}

static void drain(annfw_xcp_t *x)
{
    uint8_t buf[600];
    uint16_t n;
    for (;;) {
        uint8_t h[2];
        n = annfw_xcp_next_packet(x, buf, (uint16_t)sizeof buf);
        if (n == 0u) {
            if (annfw_xcp_pending(x)) continue;   /* a checksum in progress */
            break;
        }
        h[0] = (uint8_t)(n & 0xFFu);
        h[1] = (uint8_t)(n >> 8);
        fwrite(h, 1, 2, stdout);
        fwrite(buf, 1, n, stdout);
    }
    fwrite("\0\0", 1, 2, stdout);
    fflush(stdout);
}

int main(int argc, char **argv)
{
    static mem_t m;
    static annfw_xcp_t x;
    static uint8_t pkt[70000];
    annfw_xcp_cfg_t c;
    unsigned i;
    memset(&c, 0, sizeof c);
    for (i = 0; i < sizeof m.ram; i++) m.ram[i] = (uint8_t)(i * 7u + 3u);
    for (i = 0; i < sizeof m.rom; i++) m.rom[i] = (uint8_t)(i < 32u ? 'a' + i % 26u : i * 13u + 1u);
    memcpy(m.rom + 32, "unit", 4);
    c.seg[0].base = m.ram;
    c.seg[0].size = sizeof m.ram;
    c.seg[1].base = m.cal;
    c.seg[1].size = sizeof m.cal;
    c.seg[1].write = cal_write;
    c.seg[1].ctx = &m;
    c.seg[2].base = m.rom;
    c.seg[2].size = sizeof m.rom;
    c.seg[3].base = m.calls;
    c.seg[3].size = sizeof m.calls;
    c.n_seg = 4;
    c.ids[0].type = 5;
    c.ids[0].ext = 2;
    c.ids[0].len = 32;
    c.ids[1].type = 0;
    c.ids[1].ext = 2;
    c.ids[1].off = 32;
    c.ids[1].len = 4;
    c.ids[2].type = 4;
    c.ids[2].ext = 2;
    c.ids[2].off = 0;
    c.ids[2].len = 0;      /* declared, not available: refused */
    c.n_ids = 3;
    c.max_cto = (uint8_t)(argc > 1 ? atoi(argv[1]) : 255);
    c.max_dto = (uint16_t)(argc > 2 ? atoi(argv[2]) : 512);
    c.ts_bytes = 4;
    c.now_us = clock_us;
    if (annfw_xcp_init(&x, &c) != 0) return 3;
    for (;;) {
        uint8_t h[3];
        uint16_t n;
        if (!get(h, 3)) return 0;
        n = (uint16_t)(h[1] | (h[2] << 8));
        if (n > 0u && !get(pkt, n)) return 0;
        switch (h[0]) {
        case 0:
            annfw_xcp_rx_cto(&x, n ? pkt : NULL, n);
            drain(&x);
            break;
        case 2: drain(&x); break;
        case 3:
            if (n >= 5u) {
                uint32_t t = (uint32_t)pkt[1] | ((uint32_t)pkt[2] << 8) | ((uint32_t)pkt[3] << 16) |
                             ((uint32_t)pkt[4] << 24);
                annfw_xcp_event(&x, pkt[0], t);
            }
            break;
        case 4:
            if (n >= 2u) {
                uint32_t off = (uint32_t)(pkt[0] | (pkt[1] << 8));
                uint32_t k;
                for (k = 0; k + 2u < n && off + k < sizeof m.ram; k++) m.ram[off + k] = pkt[2u + k];
            }
            break;
        default: return 4;
        }
    }
}
