/*
 * xcp_sxi_cmsdk.h - XCP on SxI on a second CMSDK APB UART: mps2-an386's UART1 (0x40005000, RX = IRQ 2),
 * beside annfw's link on UART0 (docs/xcp.md, "SxI").
 *
 *   static xcp_sxi_cmsdk_t s;
 *   xcp_sxi_cmsdk_init(&s, ANNFW_CORE_HZ, ANNFW_XCP_SXI_BAUD, ANNFW_XCP_SXI_MAX_CTO);
 *   main loop:  busy = xcp_sxi_cmsdk_service(&s, &xcp, now_ms);   (port_idle() only when !busy)
 *
 * Receive: the RX interrupt (UART1RX_Handler) moves bytes into a ring buffer, so a byte on UART1 wakes
 * the core from port_idle's WFI like one on UART0 (polled RX would wait for the next SysTick).  The
 * main loop hands them to the framing (annfw_xcp_sxi_rx), and after ANNFW_XCP_SXI_IDLE_MS without a
 * byte calls annfw_xcp_sxi_idle.  Transmit: non-blocking; the message being sent goes out while the
 * UART takes bytes (TXFULL clear), at most ANNFW_XCP_SXI_TX_ROUND bytes per call, the next message is
 * framed when it is done.  Everything but the
 * ring's producer runs in the main loop; the DAQ events only fill the slave's queues.
 */
#ifndef ANNFW_XCP_SXI_CMSDK_H
#define ANNFW_XCP_SXI_CMSDK_H

#include <stddef.h>
#include <stdint.h>

#include "annfw_xcp.h"
#include "annfw_xcp_tl.h"
#include "uart_cmsdk.h"

#ifndef ANNFW_XCP_SXI_UART_BASE
#define ANNFW_XCP_SXI_UART_BASE 0x40005000u   /* mps2-an385/an386/an500 UART1 */
#endif
#ifndef ANNFW_XCP_SXI_RX_IRQ
#define ANNFW_XCP_SXI_RX_IRQ 2u
#endif
#ifndef ANNFW_XCP_SXI_BAUD
#define ANNFW_XCP_SXI_BAUD 1000000u            /* BAUDDIV 25 at 25 MHz (>= 16) */
#endif
#ifndef ANNFW_XCP_SXI_IDLE_MS
#define ANNFW_XCP_SXI_IDLE_MS 100u             /* quiet line: a partial message is dropped */
#endif
#ifndef ANNFW_XCP_SXI_RX_BUFFER
#define ANNFW_XCP_SXI_RX_BUFFER 256u           /* a power of two */
#endif
#ifndef ANNFW_XCP_SXI_TX_ROUND
#define ANNFW_XCP_SXI_TX_ROUND 80u             /* bytes per xcp_sxi_cmsdk_service call, at most */
#endif
#ifndef ANNFW_XCP_SXI_MAX_DTO_BUF
#define ANNFW_XCP_SXI_MAX_DTO_BUF 64u          /* >= ANNFW_XCP_SXI_MAX_DTO and ANNFW_XCP_SXI_MAX_CTO */
#endif

typedef struct {
    annfw_xcp_sxi_t sxi;
    uint8_t tx[ANNFW_XCP_SXI_OVERHEAD + ANNFW_XCP_SXI_MAX_DTO_BUF];
    uint16_t tx_len, tx_off;
    uint32_t last_rx_ms;        /* when the last byte came */
    uint32_t tx_msgs;
} xcp_sxi_cmsdk_t;

/* UART1 at baud for a peripheral clock of pclk_hz (BAUDDIV = pclk / baud, at least 16), its RX
 * interrupt on; the framing with MAX_CTO max_cto. */
void xcp_sxi_cmsdk_init(xcp_sxi_cmsdk_t *s, uint32_t pclk_hz, uint32_t baud, uint8_t max_cto);
/* One round of the main loop: received bytes to the slave, the idle timeout, every message the UART
 * takes now.  Returns nonzero while there is more to send now (a message that did not go out whole,
 * a packet waiting, a BUILD_CHECKSUM under way): the caller must not sleep then. */
int xcp_sxi_cmsdk_service(xcp_sxi_cmsdk_t *s, annfw_xcp_t *x, uint32_t now_ms);
/* Bytes lost by a full ring or a hardware RX overrun. */
uint32_t xcp_sxi_cmsdk_overflows(void);
/* Bytes waiting in the ring (port_idle must not sleep on them). */
size_t xcp_sxi_cmsdk_rx_pending(void);

void UART1RX_Handler(void);

#endif
