/*
 * port_cortex_m.c - port.h on the Cortex-M boards: SysTick tick, UART0 link.
 *
 * mps2-an385/an386/an500/an505 (qemu-m3/m4/m7/m33): the CMSDK UART, core clock 25 MHz
 * (ANNFW_CORE_HZ; the cores' defines override it), so 400 Hz is a SysTick reload of 62500 - 1.
 * With ANNFW_PORT_NRF51, the BBC micro:bit (nRF51822, qemu-m0): its own UART, 16 MHz.
 * port_exit uses semihosting when a semihosting layer is linked (batch runs, QEMU) and spins otherwise.
 */
#include "port.h"

#if defined(ANNFW_PORT_NRF51)
#include "uart_nrf51.h"
#ifndef ANNFW_CORE_HZ
#define ANNFW_CORE_HZ 16000000u
#endif
#ifndef ANNFW_UART_BAUD
#define ANNFW_UART_BAUD 0x01D7E000u /* BAUDRATE register: 115200 */
#endif
#define UART_INIT() nrf51_uart_init(ANNFW_UART_BAUD, 1)
#define UART(fn) nrf51_uart_##fn
#else
#include "uart_cmsdk.h"
#ifndef ANNFW_CORE_HZ
#define ANNFW_CORE_HZ 25000000u
#endif
#ifndef ANNFW_UART_BAUD
#define ANNFW_UART_BAUD 115200u
#endif
#define UART_INIT() cmsdk_uart_init(ANNFW_CORE_HZ, ANNFW_UART_BAUD, 1)
#define UART(fn) cmsdk_uart_##fn
#endif

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_CSR_ENABLE 0x1u
#define SYST_CSR_TICKINT 0x2u
#define SYST_CSR_CLKSOURCE 0x4u

void SysTick_Handler(void);
void semihost_exit(int status) __attribute__((noreturn, weak));

static volatile uint32_t ticks;
static uint32_t ticks_seen;

void SysTick_Handler(void)
{
    ticks++;
}

void port_init(void)
{
    UART_INIT();
}

void port_tick_start(uint32_t hz)
{
    SYST_CSR = 0u;
    SYST_RVR = ANNFW_CORE_HZ / hz - 1u;
    SYST_CVR = 0u;
    ticks = 0u;
    ticks_seen = 0u;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
}

uint32_t port_tick_wait(void)
{
    uint32_t now;
    uint32_t n;
    while ((now = ticks) == ticks_seen) {
        __asm__ volatile("wfi");
    }
    n = now - ticks_seen;
    ticks_seen = now;
    return n;
}

void port_idle(void)
{
    /* With PRIMASK set an interrupt that becomes pending still ends WFI, and one
     * that arrived before the check is seen by it: no lost wake-up. */
    __asm__ volatile("cpsid i" ::: "memory");
    if (UART(rx_pending)() == 0u) {
        __asm__ volatile("wfi");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}

uint32_t port_ticks(void)
{
    return ticks;
}

size_t port_link_read(void *buf, size_t max)
{
    return UART(read)(buf, max);
}

size_t port_link_write(const void *buf, size_t len)
{
    UART(write)(buf, len);
    return len;
}

uint32_t port_link_overflows(void)
{
    return UART(overflows)();
}

void port_exit(int status)
{
    if (semihost_exit) {
        semihost_exit(status);
    }
    for (;;) {
        __asm__ volatile("wfi");
    }
}
