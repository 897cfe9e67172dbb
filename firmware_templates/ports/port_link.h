/*
 * port_link.h - the annfw link layer (firmware_templates/link) on a port's byte link.
 *
 *   port_init();
 *   port_link_attach(&link, &app_callbacks, node, 1000u);
 *   port_tick_start(1000u);
 *   annfw_link_announce(&link);
 *   for (;;) {
 *       if (port_link_service(&link) == 0u) {
 *           port_idle();
 *       }
 *   }
 *
 * On mps2-an386 the link is UART0 (QEMU: -serial tcp:...,nodelay=on, see
 * codegen.targets.qemu_m4.spawn_elf), on the host stdin/stdout.
 */
#ifndef ANNFW_PORT_LINK_H
#define ANNFW_PORT_LINK_H

#include "annfw_link.h"
#include "port.h"

/* annfw_link_init with the port's UART as the HAL; tick_hz is the rate that
 * port_tick_start runs at (the link clock is derived from it). */
void port_link_attach(annfw_link_t *l, const annfw_link_app_t *app, uint8_t node, uint32_t tick_hz);
/* Feed every received byte to the link and advance its clock; returns the
 * number of bytes received (0: nothing to do, the caller may port_idle()). */
size_t port_link_service(annfw_link_t *l);

#endif
