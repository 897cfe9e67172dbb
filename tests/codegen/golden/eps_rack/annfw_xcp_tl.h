/*
 * annfw_xcp_tl.h - XCP transport framing around the packet processor (annfw_xcp.h; docs/xcp.md).
 *
 * XCP on Ethernet (TCP and UDP): every message is LEN (u16, the packet's length) + CTR (u16) +
 * the packet, Intel byte order.  The slave counts CTR up by one per message it sends (RES, ERR,
 * EV, DAQ alike).  TCP is a byte stream: annfw_xcp_eth_rx takes any chunk of it.  A UDP datagram
 * carries whole messages: annfw_xcp_eth_rx_datagram takes one (a partial message at its end is
 * dropped).  annfw_xcp_eth_tx frames the next packet for sending.
 *
 * XCP on SxI (a UART): LEN (u16) + CTR (u16) + the packet + FILL (one 0x00 byte when 4 + LEN is
 * odd) + CHECKSUM (u16), Intel byte order: pyxcp's HEADER_LEN_CTR_WORD + CHECKSUM_WORD.  The
 * checksum is the sum, modulo 2^16, of the little-endian 16-bit words of header, packet and fill
 * (the bytes pyxcp's XcpFraming writes; no SYNC/ESC byte stuffing).  A UART loses and corrupts
 * bytes, so the receiver resynchronises: a header whose LEN is 0 or above MAX_CTO, or a message
 * whose checksum fails, drops its first byte only, and the bytes after it are scanned again for a
 * header that parses and checks (each received byte is dropped at most once: bounded work).  A
 * lost byte therefore costs the message it was in, never the link.  annfw_xcp_sxi_idle, called by
 * the port when the line has been quiet for its inter-message timeout, scans and then drops a
 * partial message (the master waits for the answer before it sends again, so no byte completes
 * it).  docs/xcp.md, "SxI".
 *
 * The sockets and the UART are the port's (firmware_templates/link/sim_xcp.c on the simulated host
 * target, ports/cortex_m/xcp_sxi_cmsdk.c on mps2's UART1); this file only frames bytes.  One
 * context: the main loop.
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

/* ------------------------------------------------------------------ SxI */

/* header + the largest packet + fill + checksum */
#define ANNFW_XCP_SXI_OVERHEAD 7u
#define ANNFW_XCP_SXI_BUF (ANNFW_XCP_SXI_OVERHEAD + ANNFW_XCP_MAX_CTO_BUF)

struct annfw_xcp_sxi_s {
    uint16_t ctr;                  /* CTR of the next message sent */
    uint16_t have;                 /* bytes in buf: a message being received, from its first byte */
    uint8_t max_cto;               /* the largest LEN taken (MAX_CTO of the transport) */
    uint32_t rx_msgs;              /* messages taken */
    uint32_t rx_bad;               /* headers refused (LEN 0 or > max_cto) and checksums failed */
    uint32_t rx_dropped;           /* bytes dropped while resynchronising (idle included) */
    uint8_t buf[ANNFW_XCP_SXI_BUF];
};
typedef struct annfw_xcp_sxi_s annfw_xcp_sxi_t;

/* max_cto: the transport's MAX_CTO (ANNFW_XCP_SXI_MAX_CTO), at most ANNFW_XCP_MAX_CTO_BUF. */
void annfw_xcp_sxi_init(annfw_xcp_sxi_t *t, uint8_t max_cto);
/* n received bytes; each message that parses and checks goes to annfw_xcp_rx_cto. */
void annfw_xcp_sxi_rx(annfw_xcp_sxi_t *t, annfw_xcp_t *x, const uint8_t *data, size_t n);
/* The line has been quiet for the port's inter-message timeout: the buffered bytes are scanned for a
 * whole message, the rest dropped.  Nothing to do when nothing is buffered (t->have == 0). */
void annfw_xcp_sxi_idle(annfw_xcp_sxi_t *t, annfw_xcp_t *x);
/* The next message (header + packet + fill + checksum) into dst, cap >= 7 + MAX_DTO (and MAX_CTO);
 * its length or 0. */
uint16_t annfw_xcp_sxi_tx(annfw_xcp_sxi_t *t, annfw_xcp_t *x, uint8_t *dst, uint16_t cap);
/* The SxI checksum of n bytes (the word sum above; an odd n counts a 0x00 fill byte after them). */
uint16_t annfw_xcp_sxi_checksum(const uint8_t *p, size_t n);

#ifdef __cplusplus
}
#endif

#endif /* ANNFW_XCP_TL_H */
