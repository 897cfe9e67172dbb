/*
 * annfw_xcp_tl.c - XCP transport framing (annfw_xcp_tl.h, docs/xcp.md).
 */
#include "annfw_xcp_tl.h"

#include <string.h>

void annfw_xcp_eth_init(annfw_xcp_eth_t *t)
{
    memset(t, 0, sizeof *t);
}

void annfw_xcp_eth_rx(annfw_xcp_eth_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n)
{
    size_t i = 0;
    while (i < n) {
        if (t->have < 4u) {
            t->buf[t->have++] = data[i++];
            if (t->have == 4u) t->len = (uint16_t)(t->buf[0] | (t->buf[1] << 8));
            if (t->have < 4u || t->len > 0u) continue;
        } else {
            /* the packet's bytes: stored while they fit the buffer, else only counted */
            size_t take = (size_t)(4u + t->len - t->have);
            if (take > n - i) take = n - i;
            if (t->have + take <= sizeof t->buf) memcpy(t->buf + t->have, data + i, take);
            t->have = (uint16_t)(t->have + take);
            i += take;
        }
        if (t->have == 4u + t->len) {
            if (t->len > 0u && 4u + t->len <= sizeof t->buf) {
                t->rx_msgs++;
                annfw_xcp_rx_cto(x, t->buf + 4, t->len);
            } else {
                t->rx_bad++;
            }
            t->have = 0;
        }
    }
}

void annfw_xcp_eth_rx_datagram(annfw_xcp_eth_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n)
{
    t->have = 0;
    annfw_xcp_eth_rx(t, x, data, n);
    if (t->have != 0u) t->rx_bad++;   /* a partial message at the datagram's end */
    t->have = 0;
}

uint16_t annfw_xcp_eth_tx(annfw_xcp_eth_t *t, annfw_xcp_t *x, uint8_t *dst, uint16_t cap)
{
    uint16_t n;
    if (cap < 5u) return 0;
    n = annfw_xcp_next_packet(x, dst + 4, (uint16_t)(cap - 4u));
    if (n == 0u) return 0;
    dst[0] = (uint8_t)(n & 0xFFu);
    dst[1] = (uint8_t)(n >> 8);
    dst[2] = (uint8_t)(t->ctr & 0xFFu);
    dst[3] = (uint8_t)(t->ctr >> 8);
    t->ctr++;
    return (uint16_t)(n + 4u);
}

/* ------------------------------------------------------------------ SxI */

void annfw_xcp_sxi_init(annfw_xcp_sxi_t *t, uint8_t max_cto)
{
    const unsigned cap = ANNFW_XCP_MAX_CTO_BUF;   /* (unsigned: no always-false warning at 255) */
    memset(t, 0, sizeof *t);
    t->max_cto = (unsigned)max_cto > cap ? (uint8_t)cap : max_cto;
}

uint16_t annfw_xcp_sxi_checksum(const uint8_t *p, size_t n)
{
    uint32_t s = 0;
    size_t i;
    for (i = 0; i + 1u < n; i += 2u) s += (uint32_t)p[i] | ((uint32_t)p[i + 1u] << 8);
    if (n & 1u) s += p[n - 1u];   /* the fill byte 0x00 is the high byte of the last word */
    return (uint16_t)(s & 0xFFFFu);
}

/* The message length (header, packet, fill, checksum) of a packet of len bytes. */
static size_t sxi_total(size_t len)
{
    return 4u + len + ((4u + len) & 1u) + 2u;
}

static void sxi_drop(annfw_xcp_sxi_t *t, size_t k)
{
    memmove(t->buf, t->buf + k, (size_t)t->have - k);
    t->have = (uint16_t)(t->have - k);
}

/* Take every message at the front of the buffer; drop one byte at a time where none starts. */
static void sxi_scan(annfw_xcp_sxi_t *t, annfw_xcp_t *x)
{
    while (t->have >= 4u) {
        const size_t len = (size_t)t->buf[0] | ((size_t)t->buf[1] << 8);
        size_t total, body;
        if (len == 0u || len > t->max_cto) {
            t->rx_bad++;
            t->rx_dropped++;
            sxi_drop(t, 1u);
            continue;
        }
        total = sxi_total(len);
        if (t->have < total) return;              /* wait for the rest */
        body = total - 2u;
        if (annfw_xcp_sxi_checksum(t->buf, body) ==
            (uint16_t)(t->buf[body] | (t->buf[body + 1u] << 8))) {
            t->rx_msgs++;
            annfw_xcp_rx_cto(x, t->buf + 4, (uint16_t)len);
            sxi_drop(t, total);
        } else {
            t->rx_bad++;
            t->rx_dropped++;
            sxi_drop(t, 1u);
        }
    }
}

void annfw_xcp_sxi_rx(annfw_xcp_sxi_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n)
{
    size_t i = 0;
    while (i < n) {
        /* as many bytes as the buffer takes; a message is never longer than the buffer, so a
         * full buffer always holds a whole message or a header to refuse at its front */
        size_t take = sizeof t->buf - t->have;
        if (take > n - i) take = n - i;
        memcpy(t->buf + t->have, data + i, take);
        t->have = (uint16_t)(t->have + take);
        i += take;
        sxi_scan(t, x);
    }
}

void annfw_xcp_sxi_idle(annfw_xcp_sxi_t *t, annfw_xcp_t *x)
{
    while (t->have > 0u) {
        t->rx_dropped++;
        sxi_drop(t, 1u);
        sxi_scan(t, x);
    }
}

uint16_t annfw_xcp_sxi_tx(annfw_xcp_sxi_t *t, annfw_xcp_t *x, uint8_t *dst, uint16_t cap)
{
    uint16_t n;
    size_t body;
    uint16_t cs;
    if (cap < 4u + 1u + 3u) return 0;
    n = annfw_xcp_next_packet(x, dst + 4, (uint16_t)(cap - ANNFW_XCP_SXI_OVERHEAD));
    if (n == 0u) return 0;
    dst[0] = (uint8_t)(n & 0xFFu);
    dst[1] = (uint8_t)(n >> 8);
    dst[2] = (uint8_t)(t->ctr & 0xFFu);
    dst[3] = (uint8_t)(t->ctr >> 8);
    t->ctr++;
    body = 4u + (size_t)n;
    if (body & 1u) dst[body++] = 0u;              /* FILL: the checksum word starts even */
    cs = annfw_xcp_sxi_checksum(dst, body);
    dst[body] = (uint8_t)(cs & 0xFFu);
    dst[body + 1u] = (uint8_t)(cs >> 8);
    return (uint16_t)(body + 2u);
}
