/*
 * uart_cmsdk.c - CMSDK APB UART driver, see uart_cmsdk.h.
 *
 * The receive interrupt of the CMSDK UART is a level that stays asserted until
 * it is cleared in INTCLEAR, so the handler clears it FIRST and then drains the
 * data register: a byte that arrives while draining raises it again instead of
 * being stranded.  A full ring buffer drops the byte and counts it.
 */
#include "uart_cmsdk.h"
#include "byte_ring.h"

#define NVIC_ISER ((volatile uint32_t *)0xE000E100u)

#if (CMSDK_UART_RX_BUFFER & (CMSDK_UART_RX_BUFFER - 1u)) != 0u
#error "CMSDK_UART_RX_BUFFER must be a power of two"
#endif

static volatile uint8_t rx_buf[CMSDK_UART_RX_BUFFER];
static annfw_byte_ring_t rx = ANNFW_BYTE_RING_INIT(rx_buf, CMSDK_UART_RX_BUFFER);
static int rx_irq_mode;

void cmsdk_uart_init(uint32_t pclk_hz, uint32_t baud, int rx_irq)
{
    uint32_t div = baud ? pclk_hz / baud : 16u;
    cmsdk_uart_t *u = CMSDK_UART0;
    if (div < 16u) {
        div = 16u;
    }
    u->CTRL = 0u;
    u->BAUDDIV = div;
    u->STATE = CMSDK_UART_STATE_TXOVR | CMSDK_UART_STATE_RXOVR; /* write 1 to clear */
    u->INTSTATUS = 0xFu;
    annfw_ring_reset(&rx);
    rx_irq_mode = rx_irq != 0;
    if (rx_irq_mode) {
        u->CTRL = CMSDK_UART_CTRL_TXEN | CMSDK_UART_CTRL_RXEN | CMSDK_UART_CTRL_RXIRQ;
        NVIC_ISER[CMSDK_UART0_RX_IRQ >> 5] = 1u << (CMSDK_UART0_RX_IRQ & 31u);
    } else {
        u->CTRL = CMSDK_UART_CTRL_TXEN | CMSDK_UART_CTRL_RXEN;
    }
}

void cmsdk_uart_putc(uint8_t c)
{
    cmsdk_uart_t *u = CMSDK_UART0;
    while (u->STATE & CMSDK_UART_STATE_TXFULL) {
    }
    u->DATA = c;
}

void cmsdk_uart_write(const void *buf, size_t len)
{
    const uint8_t *p = (const uint8_t *)buf;
    size_t i;
    for (i = 0; i < len; i++) {
        cmsdk_uart_putc(p[i]);
    }
}

void UART0RX_Handler(void)
{
    cmsdk_uart_t *u = CMSDK_UART0;
    u->INTSTATUS = CMSDK_UART_INT_RX; /* clear before draining */
    if (u->STATE & CMSDK_UART_STATE_RXOVR) {
        u->STATE = CMSDK_UART_STATE_RXOVR;
        rx.overflows++;
    }
    while (u->STATE & CMSDK_UART_STATE_RXFULL) {
        annfw_ring_put(&rx, (uint8_t)u->DATA);
    }
}

size_t cmsdk_uart_read(void *buf, size_t max)
{
    uint8_t *p = (uint8_t *)buf;
    size_t n = 0;
    if (!rx_irq_mode) {
        cmsdk_uart_t *u = CMSDK_UART0;
        while (n < max && (u->STATE & CMSDK_UART_STATE_RXFULL)) {
            p[n++] = (uint8_t)u->DATA;
        }
        return n;
    }
    return annfw_ring_get(&rx, p, max);
}

size_t cmsdk_uart_rx_pending(void)
{
    if (!rx_irq_mode) {
        return (CMSDK_UART0->STATE & CMSDK_UART_STATE_RXFULL) ? 1u : 0u;
    }
    return annfw_ring_count(&rx);
}

int cmsdk_uart_getc(void)
{
    uint8_t c;
    return cmsdk_uart_read(&c, 1u) == 1u ? (int)c : -1;
}

uint32_t cmsdk_uart_overflows(void)
{
    return rx.overflows;
}
