/*
 * uart_nrf51.c - nRF51 UART0 driver, see uart_nrf51.h.
 *
 * Events are registers that stay set until written 0.  The receive handler
 * clears EVENTS_RXDRDY *before* reading RXD: a read that leaves bytes in the
 * UART's receive FIFO sets the event again, and so does a byte arriving
 * meanwhile, so the loop drains the FIFO without stranding a byte.  A full ring
 * drops the byte and counts it; an ERROR event (overrun) is counted too.
 */
#include "uart_nrf51.h"
#include "byte_ring.h"

#define REG(off) (*(volatile uint32_t *)(NRF51_UART0_BASE + (off)))
#define TASKS_STARTRX REG(0x000u)
#define TASKS_STARTTX REG(0x008u)
#define EVENTS_RXDRDY REG(0x108u)
#define EVENTS_TXDRDY REG(0x11Cu)
#define EVENTS_ERROR REG(0x124u)
#define INTENSET REG(0x304u)
#define INTENCLR REG(0x308u)
#define ERRORSRC REG(0x480u)
#define ENABLE REG(0x500u)
#define PSELTXD REG(0x50Cu)
#define PSELRXD REG(0x514u)
#define RXD REG(0x518u)
#define TXD REG(0x51Cu)
#define BAUDRATE REG(0x524u)
#define INTEN_RXDRDY 0x4u
#define NVIC_ISER (*(volatile uint32_t *)0xE000E100u)

#if (NRF51_UART_RX_BUFFER & (NRF51_UART_RX_BUFFER - 1u)) != 0u
#error "NRF51_UART_RX_BUFFER must be a power of two"
#endif

static volatile uint8_t rx_buf[NRF51_UART_RX_BUFFER];
static annfw_byte_ring_t rx = ANNFW_BYTE_RING_INIT(rx_buf, NRF51_UART_RX_BUFFER);
static int rx_irq_mode;

void nrf51_uart_init(uint32_t baud_reg, int rx_irq)
{
    ENABLE = 0u;
    PSELTXD = 24u; /* the micro:bit's USB bridge pins: TX P0.24, RX P0.25 */
    PSELRXD = 25u;
    BAUDRATE = baud_reg;
    ENABLE = 4u;
    EVENTS_RXDRDY = 0u;
    EVENTS_TXDRDY = 0u;
    EVENTS_ERROR = 0u;
    annfw_ring_reset(&rx);
    rx_irq_mode = rx_irq != 0;
    TASKS_STARTTX = 1u;
    TASKS_STARTRX = 1u;
    if (rx_irq_mode) {
        INTENSET = INTEN_RXDRDY;
        NVIC_ISER = 1u << NRF51_UART0_IRQ;
    } else {
        INTENCLR = 0xFFFFFFFFu;
    }
}

void nrf51_uart_putc(uint8_t c)
{
    EVENTS_TXDRDY = 0u;
    TXD = c;
    while (EVENTS_TXDRDY == 0u) {
    }
}

void nrf51_uart_write(const void *buf, size_t len)
{
    const uint8_t *p = (const uint8_t *)buf;
    size_t i;
    for (i = 0; i < len; i++) {
        nrf51_uart_putc(p[i]);
    }
}

void UART0_IRQHandler(void)
{
    if (EVENTS_ERROR != 0u) {
        EVENTS_ERROR = 0u;
        ERRORSRC = 0xFu; /* write 1 to clear */
        rx.overflows++;
    }
    while (EVENTS_RXDRDY != 0u) {
        EVENTS_RXDRDY = 0u; /* clear before reading: RXD sets it again while bytes remain */
        annfw_ring_put(&rx, (uint8_t)RXD);
    }
}

size_t nrf51_uart_read(void *buf, size_t max)
{
    uint8_t *p = (uint8_t *)buf;
    size_t n = 0;
    if (!rx_irq_mode) {
        while (n < max && EVENTS_RXDRDY != 0u) {
            EVENTS_RXDRDY = 0u;
            p[n++] = (uint8_t)RXD;
        }
        return n;
    }
    return annfw_ring_get(&rx, p, max);
}

size_t nrf51_uart_rx_pending(void)
{
    if (!rx_irq_mode) {
        return EVENTS_RXDRDY != 0u ? 1u : 0u;
    }
    return annfw_ring_count(&rx);
}

uint32_t nrf51_uart_overflows(void)
{
    return rx.overflows;
}
