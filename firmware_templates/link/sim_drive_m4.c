/*
 * sim_drive_m4.c - the simulated drive (sim_drive.c, built with -DANNFW_PORT_MAIN) on the
 * Cortex-M port: the link on UART0 (mps2-an386 under QEMU: a loopback TCP socket, see
 * codegen.targets.qemu_m4.spawn_elf), the link clock and the 400 Hz stream period from
 * SysTick at SIM_TICK_HZ.  PIL steps are executed as they arrive.
 */
#include "port.h"
#include "port_link.h"
#include "sim_drive.h"

#define SIM_TICK_HZ 2000u                          /* 0.5 ms: the link clock */
#define SIM_TICKS_PER_PERIOD (SIM_TICK_HZ / 400u)  /* 400 Hz stream period */

int main(void)
{
    static annfw_link_t l;
    uint32_t last;
    uint32_t period = 0u;
    port_init();
    port_link_attach(&l, sim_drive_app(), 0u, SIM_TICK_HZ);
    port_tick_start(SIM_TICK_HZ);
    annfw_link_announce(&l);
    last = port_ticks();
    for (;;) {
        size_t n = port_link_service(&l);
        uint32_t now = port_ticks();
        sim_drive_service(&l);
        if (now - last >= SIM_TICKS_PER_PERIOD) {
            last += SIM_TICKS_PER_PERIOD;
            if (now - last > 20u * SIM_TICKS_PER_PERIOD) {
                last = now; /* stalled: resynchronise rather than burst */
            }
            sim_drive_period(&l, ++period);
        } else if (n == 0u) {
            port_idle();
        }
    }
}
