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
