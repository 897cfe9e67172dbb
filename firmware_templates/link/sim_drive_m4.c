/*
 * sim_drive_m4.c - the simulated drive (sim_drive.c, built with -DANNFW_PORT_MAIN) on the
 * Cortex-M port: the link on UART0 (mps2-an386 under QEMU: a loopback TCP socket, see
 * codegen.targets.qemu_m4.spawn_elf), the link clock and the 400 Hz stream period from
 * SysTick at SIM_TICK_HZ.  PIL steps are executed as they arrive.
 *
 * Built with -DANNFW_SIM_XCP_SXI (an mps2 board: hil/drive_target.build_sim_drive_m4(xcp_sxi=True)) it
 * also serves XCP on SxI on UART1 (ports/cortex_m/xcp_sxi_cmsdk.c, docs/xcp.md): event 0 after every
 * control step, event 1 every ANNFW_XCP_COMM_PRESCALER-th commutation step (sim_drive.c), DAQ
 * timestamps from SysTick (1 us) in stream mode and the simulated step time in PIL; framing and
 * transmission in this main loop only.
 */
#include "port.h"
#include "port_link.h"
#include "sim_drive.h"

#define SIM_TICK_HZ 2000u                          /* 0.5 ms: the link clock */
#define SIM_TICKS_PER_PERIOD (SIM_TICK_HZ / 400u)  /* 400 Hz stream period */

#ifdef ANNFW_SIM_XCP_SXI
#include "annfw_xcp_drive.h"
#include "uart_cmsdk.h"
#include "xcp_sxi_cmsdk.h"

#ifndef ANNFW_CORE_HZ
#define ANNFW_CORE_HZ 25000000u
#endif
#define SIM_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SIM_SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SIM_ICSR (*(volatile uint32_t *)0xE000ED04u)
#define SIM_ICSR_PENDSTSET (1u << 26)

/* The DAQ clock (1 us): SysTick's tick count and its down-counter.  The counter may have wrapped with its
 * interrupt still pending (not yet counted): then the time is in the next tick.  Read again when a tick was
 * counted in between. */
static uint32_t xcp_now_us(void *ctx)
{
    uint32_t t, cv0, cv1, pend;
    (void)ctx;
    do {
        t = port_ticks();
        cv0 = SIM_SYST_CVR;
        pend = SIM_ICSR & SIM_ICSR_PENDSTSET;   /* a wrap before this read is pending here ... */
        cv1 = SIM_SYST_CVR;                     /* ... and then this value is after it */
    } while (t != port_ticks());
    if (pend) {
        t++;
        cv0 = cv1;
    }
    return t * (1000000u / SIM_TICK_HZ) + (SIM_SYST_RVR - cv0) / (ANNFW_CORE_HZ / 1000000u);
}

/* port_idle with UART1's ring checked too: a byte that came before the check is not slept on. */
static void sim_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    if (cmsdk_uart_rx_pending() == 0u && xcp_sxi_cmsdk_rx_pending() == 0u) {
        __asm__ volatile("wfi");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}
#else
#define sim_idle port_idle
#endif

int main(void)
{
    static annfw_link_t l;
    uint32_t last;
    uint32_t period = 0u;
#ifdef ANNFW_SIM_XCP_SXI
    static annfw_xcp_t xcp;
    static xcp_sxi_cmsdk_t xs;
#endif
    port_init();
    port_link_attach(&l, sim_drive_app(), 0u, SIM_TICK_HZ);
#ifdef ANNFW_SIM_XCP_SXI
    xcp_sxi_cmsdk_init(&xs, ANNFW_CORE_HZ, ANNFW_XCP_SXI_BAUD, ANNFW_XCP_SXI_MAX_CTO);
    if (annfw_xcp_drive_init(&xcp, sim_drive_drive(), ANNFW_XCP_SXI_MAX_CTO, ANNFW_XCP_SXI_MAX_DTO, xcp_now_us,
                             NULL) != 0) {
        port_exit(3);
    }
    sim_drive_attach_xcp(&xcp, xcp_now_us);   /* after sim_drive_app(), which clears the application */
#endif
    port_tick_start(SIM_TICK_HZ);
    annfw_link_announce(&l);
    last = port_ticks();
    for (;;) {
        size_t n = port_link_service(&l);
        uint32_t now = port_ticks();
        int busy = 0;
        sim_drive_service(&l);
#ifdef ANNFW_SIM_XCP_SXI
        busy = xcp_sxi_cmsdk_service(&xs, &xcp, now / (SIM_TICK_HZ / 1000u));
#endif
        if (now - last >= SIM_TICKS_PER_PERIOD) {
            last += SIM_TICKS_PER_PERIOD;
            if (now - last > 20u * SIM_TICKS_PER_PERIOD) {
                last = now; /* stalled: resynchronise rather than burst */
            }
            sim_drive_period(&l, ++period);
        } else if (n == 0u && !busy) {
            sim_idle();
        }
    }
}
