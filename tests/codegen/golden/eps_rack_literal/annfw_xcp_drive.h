/*
 * annfw_xcp_drive.h - the XCP slave (annfw_xcp.h) on a drive instance, with annfw's address map
 * (docs/xcp.md):
 *   ext 0  the annfw_drive_t instance, offset = offsetof(annfw_drive_t, field): read only
 *   ext 1  the calibration page d->cal (annfw_cal_t), the values in force: DOWNLOAD goes through
 *          annfw_cal_write (range-checked, applied at the start of the next control step); empty
 *          (every access refused) on a board without [calibration]
 *   ext 2  the identification ROM annfw_xcp_rom[] (annfw_xcp_rom.h): EPK, name, A2L file name, A2L
 *
 *   annfw_xcp_t x;
 *   annfw_xcp_drive_init(&x, &drive, ANNFW_XCP_ETH_MAX_CTO, ANNFW_XCP_ETH_MAX_DTO, now_us, ctx);
 *   after annfw_control_step(&drive):   annfw_xcp_event(&x, ANNFW_XCP_EVENT_CONTROL, t_us);
 *   in the commutation step:            annfw_xcp_comm_step(&x, &comm_count, t_us);
 */
#ifndef ANNFW_XCP_DRIVE_H
#define ANNFW_XCP_DRIVE_H

#include <stdint.h>

#include "annfw_drive.h"
#include "annfw_xcp.h"

/* 0, or -1 for a bad MAX_CTO/MAX_DTO.  now_us (may be NULL) answers GET_DAQ_CLOCK. */
int annfw_xcp_drive_init(annfw_xcp_t *x, annfw_drive_t *d, uint8_t max_cto, uint16_t max_dto,
                         uint32_t (*now_us)(void *ctx), void *clock_ctx);

/* Event 1 from the commutation step: every ANNFW_XCP_COMM_PRESCALER-th call fires it.  *count is
 * the caller's counter (owned by the commutation step's context). */
void annfw_xcp_comm_step(annfw_xcp_t *x, uint16_t *count, uint32_t t_us);

#endif /* ANNFW_XCP_DRIVE_H */
