/*
 * loop_400hz.c - the periodic control loop skeleton, the same on every port.
 *
 * port_init, app_init, then one app_step per tick of ANNFW_LOOP_HZ (400 Hz).
 * A step that overruns its period is counted (annfw_loop_overruns) and the
 * loop goes on with the next tick; it never tries to catch up.
 */
#include "port.h"

volatile uint32_t annfw_loop_overruns;

int main(void)
{
    uint32_t tick = 0;
    port_init();
    app_init();
    port_tick_start(ANNFW_LOOP_HZ);
    for (;;) {
        uint32_t n = port_tick_wait();
        if (n > 1u) {
            annfw_loop_overruns += n - 1u;
        }
        tick += n;
        if (app_step(tick) != 0) {
            break;
        }
    }
    return 0;
}
