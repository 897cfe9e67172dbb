/*
 * annfw_xcp_tl.h - XCP transport framing around the packet processor (annfw_xcp.h; docs/xcp.md).
 *
 * XCP on Ethernet (TCP and UDP): every message is LEN (u16, the packet's length) + CTR (u16) +
 * the packet, Intel byte order.  The slave counts CTR up by one per message it sends (RES, ERR,
 * EV, DAQ alike).  TCP is a byte stream: annfw_xcp_eth_rx takes any chunk of it.  A UDP datagram
 * carries whole messages: annfw_xcp_eth_rx_datagram takes one (a partial message at its end is
 * dropped).  annfw_xcp_eth_tx frames the next packet for sending.
 *
 * The sockets are the port's (firmware_templates/link/sim_xcp.c on the simulated host target);
 * this file only frames bytes.  One context: the main loop.
 */
#ifndef ANNFW_XCP_TL_H
#define ANNFW_XCP_TL_H

#include <stddef.h>
#include <stdint.h>

#include "annfw_xcp.h"

#ifdef __cplusplus
extern "C" {
#endif

struct annfw_xcp_eth_s {
    uint16_t ctr;                  /* CTR of the next message sent */
    uint16_t have;                 /* bytes of the message being received */
    uint16_t len;                  /* its packet length (valid once the header is in) */
    uint32_t rx_msgs, rx_bad;      /* messages taken; messages dropped (longer than MAX_CTO) */
    uint8_t buf[4u + ANNFW_XCP_MAX_CTO_BUF];
};
typedef struct annfw_xcp_eth_s annfw_xcp_eth_t;

void annfw_xcp_eth_init(annfw_xcp_eth_t *t);
/* TCP: n received bytes; each complete message goes to annfw_xcp_rx_cto. */
void annfw_xcp_eth_rx(annfw_xcp_eth_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n);
/* UDP: one datagram. */
void annfw_xcp_eth_rx_datagram(annfw_xcp_eth_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n);
/* The next message (header + packet) into dst, cap >= 4 + MAX_DTO; its length or 0. */
uint16_t annfw_xcp_eth_tx(annfw_xcp_eth_t *t, annfw_xcp_t *x, uint8_t *dst, uint16_t cap);

#ifdef __cplusplus
}
#endif

#endif /* ANNFW_XCP_TL_H */
