/*
 * annfw_xcp_drive.c - annfw's XCP address map on a drive instance (annfw_xcp_drive.h, docs/xcp.md).
 */
#include "annfw_xcp_drive.h"

#include <stddef.h>

#include "annfw_xcp_rom.h"

/* ANNFW_CAL_PAGE (annfw_drive.h): 1 when the drive has a calibration page d->cal and annfw_cal_write */
#ifndef ANNFW_CAL_PAGE
#define ANNFW_CAL_PAGE 0
#endif

#if ANNFW_CAL_PAGE
static int cal_write(void *ctx, uint32_t off, const uint8_t *src, uint32_t len)
{
    return annfw_cal_write((annfw_drive_t *)ctx, off, src, len);
}
#endif

int annfw_xcp_drive_init(annfw_xcp_t *x, annfw_drive_t *d, uint8_t max_cto, uint16_t max_dto,
                         uint32_t (*now_us)(void *ctx), void *clock_ctx)
{
    annfw_xcp_cfg_t c;
    uint8_t i;
    static const uint8_t id_type[4] = {5u, 0u, 1u, 4u};   /* EPK, name, A2L file name, A2L text */
    static const uint32_t id_off[4] = {ANNFW_XCP_ROM_EPK_OFF, ANNFW_XCP_ROM_NAME_OFF, ANNFW_XCP_ROM_A2LNAME_OFF,
                                       ANNFW_XCP_ROM_A2L_OFF};
    static const uint32_t id_len[4] = {ANNFW_XCP_ROM_EPK_LEN, ANNFW_XCP_ROM_NAME_LEN, ANNFW_XCP_ROM_A2LNAME_LEN,
                                       ANNFW_XCP_ROM_A2L_LEN};
    c.seg[0].base = (const uint8_t *)d;
    c.seg[0].size = (uint32_t)sizeof *d;
    c.seg[0].write = NULL;                       /* the drive's state: measurable, never written over XCP */
    c.seg[0].ctx = NULL;
#if ANNFW_CAL_PAGE
    c.seg[1].base = (const uint8_t *)&d->cal;
    c.seg[1].size = (uint32_t)sizeof d->cal;
    c.seg[1].write = cal_write;
    c.seg[1].ctx = d;
#else
    c.seg[1].base = NULL;                        /* no [calibration]: an empty segment */
    c.seg[1].size = 0;
    c.seg[1].write = NULL;
    c.seg[1].ctx = NULL;
#endif
    c.seg[2].base = annfw_xcp_rom;
    c.seg[2].size = (uint32_t)sizeof annfw_xcp_rom;
    c.seg[2].write = NULL;
    c.seg[2].ctx = NULL;
    c.n_seg = 3;
    for (i = 0; i < 4u; i++) {
        c.ids[i].type = id_type[i];
        c.ids[i].ext = 2;
        c.ids[i].off = id_off[i];
        c.ids[i].len = id_len[i];
    }
    c.n_ids = 4;
    c.max_cto = max_cto;
    c.max_dto = max_dto;
    c.ts_bytes = 4;
    c.now_us = now_us;
    c.clock_ctx = clock_ctx;
    return annfw_xcp_init(x, &c);
}

void annfw_xcp_comm_step(annfw_xcp_t *x, uint16_t *count, uint32_t t_us)
{
    if (++*count >= ANNFW_XCP_COMM_PRESCALER) {
        *count = 0;
        annfw_xcp_event(x, ANNFW_XCP_EVENT_COMMUTATION, t_us);
    }
}
