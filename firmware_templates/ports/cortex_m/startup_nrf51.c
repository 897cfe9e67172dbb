/*
 * startup_nrf51.c - vector table and reset handler for the Cortex-M0 of the nRF51822
 * (BBC micro:bit, qemu-system-arm -M microbit: qemu-m0).
 *
 * As startup.c, for ARMv6-M: no MemManage/BusFault/UsageFault/DebugMon (their
 * slots are reserved), no FPU, and the nRF51's 32 interrupts (UART0 = IRQ 2).
 * Reset_Handler copies .data, zeroes .bss, runs constructors and ends with
 * annfw_raw_exit(main()) (semihost_raw.c: flush, then semihosting exit), not
 * newlib's exit(), so nothing of newlib's stdio is linked.
 */
#include <stdint.h>

#define PORT_NUM_IRQ 32

extern uint32_t _estack[];
extern uint32_t __data_load__[];
extern uint32_t __data_start__[];
extern uint32_t __data_end__[];
extern uint32_t __bss_start__[];
extern uint32_t __bss_end__[];
extern void (*__init_array_start[])(void);
extern void (*__init_array_end[])(void);

int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void port_fault(uint32_t vector);
void annfw_raw_exit(int status) __attribute__((noreturn));

#define WEAK_HANDLER(name) void name(void) __attribute__((weak, alias("Default_Handler")))
WEAK_HANDLER(NMI_Handler);
WEAK_HANDLER(HardFault_Handler);
WEAK_HANDLER(SVC_Handler);
WEAK_HANDLER(PendSV_Handler);
WEAK_HANDLER(SysTick_Handler);
/* nRF51 peripheral interrupts */
WEAK_HANDLER(UART0_IRQHandler);   /* IRQ 2 */
WEAK_HANDLER(TIMER0_IRQHandler);  /* IRQ 8 */
WEAK_HANDLER(RTC0_IRQHandler);    /* IRQ 11 */

typedef void (*vector_fn)(void);

struct vector_table {
    uint32_t *initial_sp;
    vector_fn vectors[15 + PORT_NUM_IRQ];
};

__attribute__((section(".isr_vector"), used))
const struct vector_table annfw_vector_table = {
    _estack,
    {
        Reset_Handler,      /*  1 */
        NMI_Handler,        /*  2 */
        HardFault_Handler,  /*  3 */
        0, 0, 0, 0,         /*  4-7 reserved on ARMv6-M */
        0, 0, 0,            /*  8-10 reserved */
        SVC_Handler,        /* 11 */
        0, 0,               /* 12-13 reserved */
        PendSV_Handler,     /* 14 */
        SysTick_Handler,    /* 15 */
        Default_Handler,    /* IRQ 0 POWER_CLOCK */
        Default_Handler,    /* IRQ 1 RADIO */
        UART0_IRQHandler,   /* IRQ 2 UART0 */
        Default_Handler,    /* IRQ 3 SPI0/TWI0 */
        Default_Handler,    /* IRQ 4 SPI1/TWI1 */
        Default_Handler,    /* IRQ 5 */
        Default_Handler,    /* IRQ 6 GPIOTE */
        Default_Handler,    /* IRQ 7 ADC */
        TIMER0_IRQHandler,  /* IRQ 8 TIMER0 */
        Default_Handler,    /* IRQ 9 TIMER1 */
        Default_Handler,    /* IRQ 10 TIMER2 */
        RTC0_IRQHandler,    /* IRQ 11 RTC0 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 12-15 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 16-19 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 20-23 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 24-27 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 28-31 */
    },
};

#define SCB_ICSR (*(volatile uint32_t *)0xE000ED04u)

void Reset_Handler(void)
{
    uint32_t *src;
    uint32_t *dst;
    void (**ctor)(void);

    for (src = __data_load__, dst = __data_start__; dst < __data_end__;) {
        *dst++ = *src++;
    }
    for (dst = __bss_start__; dst < __bss_end__;) {
        *dst++ = 0u;
    }
    for (ctor = __init_array_start; ctor < __init_array_end; ctor++) {
        (*ctor)();
    }
    annfw_raw_exit(main());
}

__attribute__((weak)) void port_fault(uint32_t vector)
{
    (void)vector;
    for (;;) {
    }
}

void Default_Handler(void)
{
    port_fault(SCB_ICSR & 0x3Fu); /* VECTACTIVE */
}
