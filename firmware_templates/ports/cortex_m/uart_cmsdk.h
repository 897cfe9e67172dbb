/*
 * uart_cmsdk.h - driver for the Arm CMSDK APB UART (mps2-an386 UART0 at 0x40004000).
 *
 * Transmit is polled.  Receive is interrupt driven into a ring buffer
 * (UART0RX_Handler, IRQ 0) or polled when the IRQ is not enabled.
 */
#ifndef ANNFW_UART_CMSDK_H
#define ANNFW_UART_CMSDK_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    volatile uint32_t DATA;      /* 0x00 */
    volatile uint32_t STATE;     /* 0x04: bit0 TX full, bit1 RX full, bit2 TX overrun, bit3 RX overrun */
    volatile uint32_t CTRL;      /* 0x08: bit0 TX en, bit1 RX en, bit2 TX irq, bit3 RX irq */
    volatile uint32_t INTSTATUS; /* 0x0C: read status / write 1 to clear: bit0 TX, bit1 RX */
    volatile uint32_t BAUDDIV;   /* 0x10: >= 16 */
} cmsdk_uart_t;

/* mps2-an385/an386/an500: UART0 at 0x40004000, RX = IRQ 0.  Another board (mps2-an505: the
 * Secure alias 0x50200000, RX = IRQ 32) defines ANNFW_CMSDK_UART0_BASE / _RX_IRQ. */
#ifndef ANNFW_CMSDK_UART0_BASE
#define ANNFW_CMSDK_UART0_BASE 0x40004000u
#endif
#ifndef ANNFW_CMSDK_UART0_RX_IRQ
#define ANNFW_CMSDK_UART0_RX_IRQ 0u
#endif
#define CMSDK_UART0 ((cmsdk_uart_t *)ANNFW_CMSDK_UART0_BASE)
#define CMSDK_UART0_RX_IRQ ANNFW_CMSDK_UART0_RX_IRQ

#define CMSDK_UART_STATE_TXFULL 0x1u
#define CMSDK_UART_STATE_RXFULL 0x2u
#define CMSDK_UART_STATE_TXOVR 0x4u
#define CMSDK_UART_STATE_RXOVR 0x8u
#define CMSDK_UART_CTRL_TXEN 0x1u
#define CMSDK_UART_CTRL_RXEN 0x2u
#define CMSDK_UART_CTRL_RXIRQ 0x8u
#define CMSDK_UART_INT_RX 0x2u

#ifndef CMSDK_UART_RX_BUFFER
#define CMSDK_UART_RX_BUFFER 256u /* a power of two */
#endif

/* Enable UART0 at baud for a peripheral clock of pclk_hz; rx_irq != 0 enables
 * the receive interrupt and the ring buffer. */
void cmsdk_uart_init(uint32_t pclk_hz, uint32_t baud, int rx_irq);
void cmsdk_uart_putc(uint8_t c);
void cmsdk_uart_write(const void *buf, size_t len);
/* Non-blocking: bytes copied from the ring buffer (or the data register when
 * polled), 0 if none. */
size_t cmsdk_uart_read(void *buf, size_t max);
/* Bytes waiting (ring buffer, or the data register when polled). */
size_t cmsdk_uart_rx_pending(void);
/* -1 when nothing is waiting. */
int cmsdk_uart_getc(void);
/* Bytes dropped because the ring buffer was full, plus hardware RX overruns. */
uint32_t cmsdk_uart_overflows(void);

void UART0RX_Handler(void);

#endif
