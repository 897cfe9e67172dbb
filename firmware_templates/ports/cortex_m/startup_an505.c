/*
 * startup_an505.c - vector table and reset handler for Cortex-M33 (mps2-an505, qemu-m33).
 *
 * As startup.c (mps2-an386), with the AN505's interrupt map: IRQ 0-31 belong to
 * the IoT Kit, the FPGA's peripherals start at IRQ 32 (UART0 RX = 32, TX = 33,
 * the ORed UART overflow = 47).  The core boots Secure, VTOR_S = 0x10000000,
 * where mps2_an505.ld puts this table; with the SAU off everything runs Secure.
 *
 * No vendor SDK: the vector table is a struct (initial stack pointer, then
 * handlers), so it needs no pointer casts under -Wpedantic.  Reset_Handler
 * enables the FPU when the build uses it (hard or softfp ABI), copies .data,
 * zeroes .bss, runs constructors, then calls main() and exit() with its result.
 *
 * Every handler not defined elsewhere is Default_Handler, which calls
 * port_fault(vector) - weak here (spins), strong in semihost.c (exits the
 * emulator with status 128 + vector number, so a faulting batch run fails
 * instead of hanging).
 */
#include <stdint.h>
#include <stdlib.h>

#define PORT_NUM_IRQ 64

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

#define WEAK_HANDLER(name) void name(void) __attribute__((weak, alias("Default_Handler")))
WEAK_HANDLER(NMI_Handler);
WEAK_HANDLER(HardFault_Handler);
WEAK_HANDLER(MemManage_Handler);
WEAK_HANDLER(BusFault_Handler);
WEAK_HANDLER(UsageFault_Handler);
WEAK_HANDLER(SVC_Handler);
WEAK_HANDLER(DebugMon_Handler);
WEAK_HANDLER(PendSV_Handler);
WEAK_HANDLER(SysTick_Handler);
/* mps2-an505 expansion interrupts (CMSDK peripherals), IRQ 32 + n */
WEAK_HANDLER(UART0RX_Handler);   /* IRQ 32 */
WEAK_HANDLER(UART0TX_Handler);   /* IRQ 33 */
WEAK_HANDLER(UART1RX_Handler);   /* IRQ 34 */
WEAK_HANDLER(UART1TX_Handler);   /* IRQ 35 */
WEAK_HANDLER(UART2RX_Handler);   /* IRQ 36 */
WEAK_HANDLER(UART2TX_Handler);   /* IRQ 37 */
WEAK_HANDLER(UARTOVF_Handler);   /* IRQ 47: combined UART overflow */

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
        MemManage_Handler,  /*  4 */
        BusFault_Handler,   /*  5 */
        UsageFault_Handler, /*  6 */
        0, 0, 0, 0,         /*  7-10 reserved */
        SVC_Handler,        /* 11 */
        DebugMon_Handler,   /* 12 */
        0,                  /* 13 reserved */
        PendSV_Handler,     /* 14 */
        SysTick_Handler,    /* 15 */
        /* IRQ 0-31: the IoT Kit's own (timers, watchdogs, MPC/PPC, ...) */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /*  0- 3 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /*  4- 7 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /*  8-11 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 12-15 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 16-19 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 20-23 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 24-27 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 28-31 */
        UART0RX_Handler,    /* IRQ 32: UART0 RX (expansion IRQ 0) */
        UART0TX_Handler,    /* IRQ 33 */
        UART1RX_Handler,    /* IRQ 34 */
        UART1TX_Handler,    /* IRQ 35 */
        UART2RX_Handler,    /* IRQ 36 */
        UART2TX_Handler,    /* IRQ 37 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 38-41 UART3/4 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 42-45 UART0-3 combined */
        Default_Handler,    /* IRQ 46: UART4 combined */
        UARTOVF_Handler,    /* IRQ 47: UART overflow, all UARTs ORed (expansion IRQ 15) */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 48-51 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 52-55 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 56-59 */
        Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* 60-63 */
    },
};

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SCB_ICSR (*(volatile uint32_t *)0xE000ED04u)

void Reset_Handler(void)
{
    uint32_t *src;
    uint32_t *dst;
    void (**ctor)(void);

#if defined(__ARM_FP)
    SCB_CPACR |= 0xFu << 20; /* CP10, CP11 full access */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
    for (src = __data_load__, dst = __data_start__; dst < __data_end__;) {
        *dst++ = *src++;
    }
    for (dst = __bss_start__; dst < __bss_end__;) {
        *dst++ = 0u;
    }
    for (ctor = __init_array_start; ctor < __init_array_end; ctor++) {
        (*ctor)();
    }
    exit(main());
}

/* newlib's exit() runs __libc_fini_array, which calls _fini; there is no crti.o
 * with -nostartfiles, so the (empty) hooks live here. */
void _init(void);
void _fini(void);
void _init(void)
{
}
void _fini(void)
{
}

__attribute__((weak)) void port_fault(uint32_t vector)
{
    (void)vector;
    for (;;) {
    }
}

void Default_Handler(void)
{
    port_fault(SCB_ICSR & 0x1FFu); /* VECTACTIVE */
}
