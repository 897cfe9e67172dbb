/*
 * xcp_sxi_cmsdk.c - XCP on SxI on the CMSDK UART1 (xcp_sxi_cmsdk.h, docs/xcp.md).
 *
 * The RX interrupt is a level that stays set until cleared, so the handler clears it first and then
 * drains the data register (as uart_cmsdk.c does for UART0); a full ring drops the byte and counts
 * it.  The ring is the only state the interrupt shares with the main loop (one producer, one
 * consumer), and, being the handler's, it lives here and not in the caller's struct.
 */
#include "xcp_sxi_cmsdk.h"
#include "byte_ring.h"

#define NVIC_ISER ((volatile uint32_t *)0xE000E100u)
#define SXI_UART ((cmsdk_uart_t *)ANNFW_XCP_SXI_UART_BASE)

#if (ANNFW_XCP_SXI_RX_BUFFER & (ANNFW_XCP_SXI_RX_BUFFER - 1u)) != 0u
#error "ANNFW_XCP_SXI_RX_BUFFER must be a power of two"
#endif
#if ANNFW_XCP_SXI_MAX_DTO_BUF < ANNFW_XCP_SXI_MAX_DTO || ANNFW_XCP_SXI_MAX_DTO_BUF < ANNFW_XCP_SXI_MAX_CTO
#error "ANNFW_XCP_SXI_MAX_DTO_BUF must hold MAX_DTO and MAX_CTO of SxI"
#endif

static volatile uint8_t sxi_rx_buf[ANNFW_XCP_SXI_RX_BUFFER];
static annfw_byte_ring_t sxi_rx = ANNFW_BYTE_RING_INIT(sxi_rx_buf, ANNFW_XCP_SXI_RX_BUFFER);

void UART1RX_Handler(void)
{
    cmsdk_uart_t *u = SXI_UART;
    u->INTSTATUS = CMSDK_UART_INT_RX; /* clear before draining */
    if (u->STATE & CMSDK_UART_STATE_RXOVR) {
        u->STATE = CMSDK_UART_STATE_RXOVR;
        sxi_rx.overflows++;
    }
    while (u->STATE & CMSDK_UART_STATE_RXFULL) {
        annfw_ring_put(&sxi_rx, (uint8_t)u->DATA);
    }
}

void xcp_sxi_cmsdk_init(xcp_sxi_cmsdk_t *s, uint32_t pclk_hz, uint32_t baud, uint8_t max_cto)
{
    cmsdk_uart_t *u = SXI_UART;
    uint32_t div = baud ? pclk_hz / baud : 16u;
    uint32_t i;
    uint8_t *p = (uint8_t *)s;
    for (i = 0; i < (uint32_t)sizeof *s; i++) {
        p[i] = 0u;
    }
    annfw_xcp_sxi_init(&s->sxi, max_cto);
    if (div < 16u) {
        div = 16u;
    }
    u->CTRL = 0u;
    u->BAUDDIV = div;
    u->STATE = CMSDK_UART_STATE_TXOVR | CMSDK_UART_STATE_RXOVR; /* write 1 to clear */
    u->INTSTATUS = 0xFu;
    annfw_ring_reset(&sxi_rx);
    u->CTRL = CMSDK_UART_CTRL_TXEN | CMSDK_UART_CTRL_RXEN | CMSDK_UART_CTRL_RXIRQ;
    NVIC_ISER[ANNFW_XCP_SXI_RX_IRQ >> 5] = 1u << (ANNFW_XCP_SXI_RX_IRQ & 31u);
}

static size_t sxi_read(uint8_t *buf, size_t max)
{
    return annfw_ring_get(&sxi_rx, buf, max);
}

size_t xcp_sxi_cmsdk_rx_pending(void)
{
    return annfw_ring_count(&sxi_rx);
}

uint32_t xcp_sxi_cmsdk_overflows(void)
{
    return sxi_rx.overflows;
}

int xcp_sxi_cmsdk_service(xcp_sxi_cmsdk_t *s, annfw_xcp_t *x, uint32_t now_ms)
{
    cmsdk_uart_t *u = SXI_UART;
    uint8_t buf[32];
    size_t n;
    unsigned rounds, sent;
    int got = 0;
    while ((n = sxi_read(buf, sizeof buf)) > 0u) {
        annfw_xcp_sxi_rx(&s->sxi, x, buf, n);
        got = 1;
    }
    if (got) {
        s->last_rx_ms = now_ms;
    } else if (s->sxi.have != 0u && now_ms - s->last_rx_ms >= ANNFW_XCP_SXI_IDLE_MS) {
        annfw_xcp_sxi_idle(&s->sxi, x);
    }
    /* at most ANNFW_XCP_SXI_TX_ROUND bytes (and 8 checksum chunks) per round: the main loop comes back to
     * the link and the drive's period (in QEMU the UART never pushes back, so this is what bounds a round) */
    for (rounds = 0, sent = 0; rounds < 8u && sent < ANNFW_XCP_SXI_TX_ROUND;) {
        if (s->tx_off == s->tx_len) {
            s->tx_len = annfw_xcp_sxi_tx(&s->sxi, x, s->tx, (uint16_t)sizeof s->tx);
            s->tx_off = 0;
            if (s->tx_len == 0u) {
                if (annfw_xcp_pending(x)) {
                    rounds++;
                    continue;   /* a BUILD_CHECKSUM chunk was done: the next one */
                }
                return 0;       /* nothing to send */
            }
            s->tx_msgs++;
        }
        while (s->tx_off < s->tx_len && sent < ANNFW_XCP_SXI_TX_ROUND && !(u->STATE & CMSDK_UART_STATE_TXFULL)) {
            u->DATA = s->tx[s->tx_off++];
            sent++;
        }
        if (s->tx_off < s->tx_len) {
            return 1;           /* the UART is full, or the round's bytes are out: the rest next round */
        }
    }
    return 1;
}
