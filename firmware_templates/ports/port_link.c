/*
 * port_link.c - see port_link.h.
 */
#include "port_link.h"

static void uart_write(void *ctx, const uint8_t *data, uint16_t len)
{
    (void)ctx;
    (void)port_link_write(data, len);
}

static const annfw_link_hal_t port_hal = {uart_write, 0, 0};
static uint32_t link_tick_hz = 1000u;
static uint32_t link_last_tick;
static uint32_t link_ms_rem; /* tick remainder in 1/tick_hz ms units */

void port_link_attach(annfw_link_t *l, const annfw_link_app_t *app, uint8_t node, uint32_t tick_hz)
{
    link_tick_hz = tick_hz ? tick_hz : 1000u;
    link_last_tick = port_ticks();
    link_ms_rem = 0u;
    annfw_link_init(l, &port_hal, app, node, ANNFW_PORT_UART);
}

size_t port_link_service(annfw_link_t *l)
{
    uint8_t buf[64];
    size_t total = 0;
    size_t n;
    uint32_t now;
    while ((n = port_link_read(buf, sizeof buf)) > 0u) {
        annfw_link_rx_bytes(l, buf, n);
        total += n;
    }
    now = port_ticks();
    if (now != link_last_tick) {
        uint32_t units = (now - link_last_tick) * 1000u + link_ms_rem;
        uint32_t ms = units / link_tick_hz;
        link_ms_rem = units % link_tick_hz;
        link_last_tick = now;
        if (ms) {
            annfw_link_tick(l, ms);
        }
    }
    return total;
}
