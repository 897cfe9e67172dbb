/*
 * uart_nrf51.h - driver for the nRF51 UART0 (BBC micro:bit, qemu-m0; 0x40002000, IRQ 2).
 *
 * The same interface as uart_cmsdk.h: polled transmit (TXD, then wait for
 * EVENTS_TXDRDY), receive by interrupt (EVENTS_RXDRDY) into a 256-byte ring.
 */
#ifndef ANNFW_UART_NRF51_H
#define ANNFW_UART_NRF51_H

#include <stddef.h>
#include <stdint.h>

#define NRF51_UART0_BASE 0x40002000u
#define NRF51_UART0_IRQ 2u
#define NRF51_UART_RX_BUFFER 256u /* a power of two */

/* baud is the BAUDRATE register's value (0x01D7E000 = 115200); QEMU ignores it. */
void nrf51_uart_init(uint32_t baud_reg, int rx_irq);
void nrf51_uart_putc(uint8_t c);
void nrf51_uart_write(const void *buf, size_t len);
size_t nrf51_uart_read(void *buf, size_t max);
size_t nrf51_uart_rx_pending(void);
uint32_t nrf51_uart_overflows(void);
void UART0_IRQHandler(void);

#endif
