/*
 * sim_drive.h - the simulated drive's application (sim_drive.c) for a port's main.
 *
 *   port_init();
 *   port_link_attach(&l, sim_drive_app(), 0, tick_hz);
 *   port_tick_start(tick_hz);
 *   annfw_link_announce(&l);
 *   for (;;) { n = port_link_service(&l); sim_drive_service(&l); ... }
 *
 * sim_drive_m4.c is that main on the Cortex-M port (mps2-an386 under QEMU).
 */
#ifndef ANNFW_SIM_DRIVE_H
#define ANNFW_SIM_DRIVE_H

#include <stdint.h>
#include "annfw_drive.h"
#include "annfw_link.h"
#include "annfw_xcp.h"

/* The link callbacks of the drive; (re)initialises the drive and its context. */
const annfw_link_app_t *sim_drive_app(void);
/* Serve XCP (docs/xcp.md): after sim_drive_app(), the slave x (annfw_xcp_drive_init on
 * sim_drive_drive()) gets event 0 after every control step and event 1 every
 * ANNFW_XCP_COMM_PRESCALER-th commutation step; now_us: the stream mode's timestamps. */
void sim_drive_attach_xcp(annfw_xcp_t *x, uint32_t (*now_us)(void *ctx));
/* The drive instance (XCP segment 0). */
annfw_drive_t *sim_drive_drive(void);
/* Call after every receive: every valid host frame feeds the drive's watchdog. */
void sim_drive_service(const annfw_link_t *l);
/* One 400 Hz period: in stream mode the fast steps with the rack, the control step, telemetry. */
void sim_drive_period(annfw_link_t *l, uint32_t tick);

#endif
