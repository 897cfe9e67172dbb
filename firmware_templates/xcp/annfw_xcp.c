/*
 * annfw_xcp.c - the XCP slave's protocol layer (annfw_xcp.h; docs/xcp.md).
 *
 * Integer-only C99, no malloc, no recursion, no mutable globals: every byte of state is in
 * the annfw_xcp_t the firmware passes in.  Work per call is bounded: a command does at most
 * one MAX_CTO copy or one pass over the DAQ tables (<= ANNFW_XCP_MAX_ENTRIES); an event copies
 * the entries of the lists started on it; BUILD_CHECKSUM runs ANNFW_XCP_CHECKSUM_CHUNK bytes
 * per annfw_xcp_next_packet call.
 */
#include "annfw_xcp.h"

#include <string.h>

/* the event side publishes a sample with one store of its queue's head, after the data: the
 * compiler must not move the data stores after it (one core: no hardware barrier needed) */
#if defined(__GNUC__) || defined(__clang__)
#define XCP_BARRIER() __asm__ __volatile__("" ::: "memory")
#define XCP_NOINLINE __attribute__((noinline))
#else
#define XCP_BARRIER() ((void)0)
#define XCP_NOINLINE
#endif

#define QB ((uint32_t)ANNFW_XCP_QUEUE_BYTES)
#define EXT_NAMES 0x80u            /* internal MTA extensions 0x80 + ev: the event channel names */
#define MODE_TIMESTAMP 0x10u
#define NO_EVENT 0xFFFFu

typedef struct {
    char name[24];                 /* an array, not a pointer: the table stays in read-only data */
    uint8_t cycle, unit, priority;
} xcp_event_info_t;

static const xcp_event_info_t xcp_events[ANNFW_XCP_N_EVENTS] = ANNFW_XCP_EVENTS;

/* ------------------------------------------------------------------ little helpers */

static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void put16(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
    0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};

uint32_t annfw_xcp_crc32(uint32_t crc, const uint8_t *p, uint32_t n)
{
    uint32_t c = crc ^ 0xFFFFFFFFu;
    uint32_t i;
    for (i = 0; i < n; i++) {
        c ^= p[i];
        c = (c >> 4) ^ crc_nibble[c & 0xFu];
        c = (c >> 4) ^ crc_nibble[c & 0xFu];
    }
    return c ^ 0xFFFFFFFFu;
}

static void res_ok(annfw_xcp_t *x, uint8_t n)
{
    x->res[0] = ANNFW_XCP_PID_RES;
    x->res_len = n;
}

static void res_err(annfw_xcp_t *x, uint8_t code)
{
    x->res[0] = ANNFW_XCP_PID_ERR;
    x->res[1] = code;
    x->res_len = 2;
    x->rx_errors++;
}

/* The readable span of an extension: a segment, or (internal) an event channel's name. */
static int span(const annfw_xcp_t *x, uint8_t ext, const uint8_t **base, uint32_t *size)
{
    if (ext < x->cfg.n_seg) {
        *base = x->cfg.seg[ext].base;
        *size = x->cfg.seg[ext].size;
        return 1;
    }
    if (ext >= EXT_NAMES && ext < EXT_NAMES + ANNFW_XCP_N_EVENTS) {
        const char *s = xcp_events[ext - EXT_NAMES].name;
        *base = (const uint8_t *)s;
        *size = (uint32_t)strlen(s);
        return 1;
    }
    return 0;
}

/* 0 or the error of reading/writing [off, off + n) of ext */
static uint8_t check_range(const annfw_xcp_t *x, uint8_t ext, uint32_t off, uint32_t n)
{
    const uint8_t *b;
    uint32_t size;
    if (!span(x, ext, &b, &size)) return ANNFW_XCP_ERR_OUT_OF_RANGE;
    if (n > size || off > size - n) return ANNFW_XCP_ERR_ACCESS_DENIED;
    return 0;
}

static const uint8_t *addr_of(const annfw_xcp_t *x, uint8_t ext, uint32_t off)
{
    const uint8_t *b = NULL;
    uint32_t size = 0;
    (void)span(x, ext, &b, &size);
    return b + off;
}

/* ------------------------------------------------------------------ DAQ bookkeeping */

static void publish_masks(annfw_xcp_t *x)
{
    uint16_t m[ANNFW_XCP_N_EVENTS];
    uint8_t i;
    for (i = 0; i < ANNFW_XCP_N_EVENTS; i++) m[i] = 0;
    for (i = 0; i < x->n_daq; i++) {
        const annfw_xcp_daq_t *d = &x->daq[i];
        if (d->running && d->event < ANNFW_XCP_N_EVENTS) m[d->event] = (uint16_t)(m[d->event] | (1u << i));
    }
    XCP_BARRIER();
    for (i = 0; i < ANNFW_XCP_N_EVENTS; i++) {
        /* the short path off, the mask (one aligned store), then the short path's list, if any: an event
         * preempting this sees a consistent set at every step */
        x->fast[i].on = 0;
        XCP_BARRIER();
        x->ev_mask[i] = m[i];
        XCP_BARRIER();
        if (m[i] != 0u && (m[i] & (m[i] - 1u)) == 0u) {
            uint8_t l = 0;
            const annfw_xcp_daq_t *d;
            const annfw_xcp_odt_t *o;
            while (!(m[i] & (1u << l))) l++;
            d = &x->daq[l];
            o = &x->odt[d->first_odt];
            if (d->words && d->n_odt == 1u && d->prescaler <= 1u) {
                annfw_xcp_fast_t *f = &x->fast[i];
                f->need = d->sample_bytes;
                f->hdr = o->hdr & 0xFFFFFFu;
                f->src = x->src + o->first;
                f->n4 = (uint32_t)o->n / 4u;
                f->n1 = (uint32_t)o->n % 4u;
                f->q = &x->q[i];
                XCP_BARRIER();
                f->on = 1;
            }
        }
    }
}

static int any_running(const annfw_xcp_t *x)
{
    uint8_t i;
    for (i = 0; i < x->n_daq; i++) {
        if (x->daq[i].running) return 1;
    }
    return 0;
}

static void flush_queues(annfw_xcp_t *x)
{
    uint8_t i;
    for (i = 0; i < ANNFW_XCP_N_EVENTS; i++) {
        x->q[i].tail = x->q[i].head;
        x->q[i].overloads_seen = x->q[i].overloads;
    }
}

static void stop_all(annfw_xcp_t *x)
{
    uint8_t i;
    for (i = 0; i < x->n_daq; i++) {
        x->daq[i].running = 0;
        x->daq[i].selected = 0;
    }
    publish_masks(x);
    flush_queues(x);
}

static void free_daq(annfw_xcp_t *x)
{
    stop_all(x);
    x->n_daq = 0;
    x->n_odt_used = 0;
    x->n_entry_used = 0;
    x->daq_state = 0;
    x->ptr_valid = 0;
    memset(x->daq, 0, sizeof x->daq);
    memset(x->odt, 0, sizeof x->odt);
    memset(x->entry, 0, sizeof x->entry);
}

/* 0, or why list d cannot start: its sample (every ODT: PID, the timestamp in the first,
 * the entries) must fit MAX_DTO per packet and the event's queue as a whole. */
static uint8_t prepare_list(annfw_xcp_t *x, annfw_xcp_daq_t *d)
{
    uint32_t total = 0;
    uint8_t o;
    if (d->event >= ANNFW_XCP_N_EVENTS || d->n_odt == 0u) return ANNFW_XCP_ERR_DAQ_CONFIG;
    d->words = (d->mode & MODE_TIMESTAMP) ? 1u : 0u;   /* the word path writes the timestamp */
    for (o = 0; o < d->n_odt; o++) {
        annfw_xcp_odt_t *od = &x->odt[d->first_odt + o];
        uint32_t n = 1u + od->bytes;
        uint8_t j;
        if (o == 0u && (d->mode & MODE_TIMESTAMP)) n += x->cfg.ts_bytes;
        if (n > x->cfg.max_dto) return ANNFW_XCP_ERR_DAQ_CONFIG;
        total += 2u + n;
        od->plen = (uint16_t)n;
        od->hdr = n | ((uint32_t)(d->first_odt + o) << 16) | ((uint32_t)od->n << 24);
        od->words = 1;
        for (j = 0; j < od->n; j++) {
            if (x->entry[od->first + j].size != 4u) od->words = 0;
            x->src[od->first + j] = x->entry[od->first + j].ptr;
        }
        if (!od->words) d->words = 0;
    }
    /* at most half the queue: an empty queue then always takes a sample, wherever its head is */
    if (2u * total + 2u > QB) return ANNFW_XCP_ERR_MEMORY_OVERFLOW;
    d->sample_bytes = (uint16_t)total;
    return 0;
}

/* ------------------------------------------------------------------ commands */

static void cmd_connect(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    if (len < 2u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (p[1] > 1u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    x->connected = 1;
    x->res[1] = 0x01u | 0x04u;      /* RESOURCE: CAL/PAG (DOWNLOAD), DAQ */
    x->res[2] = 0x80u;              /* COMM_MODE_BASIC: Intel, BYTE granularity, no slave block mode, OPTIONAL */
    x->res[3] = x->cfg.max_cto;
    put16(x->res + 4, x->cfg.max_dto);
    x->res[6] = 1;                  /* protocol layer version */
    x->res[7] = 1;                  /* transport layer version */
    res_ok(x, 8);
}

static void cmd_get_id(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint8_t i;
    if (len < 2u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    for (i = 0; i < x->cfg.n_ids; i++) {
        const annfw_xcp_id_t *id = &x->cfg.ids[i];
        if (id->type == p[1] && id->len > 0u && check_range(x, id->ext, id->off, id->len) == 0u) {
            x->mta_ext = id->ext;
            x->mta = id->off;
            x->mta_valid = 1;
            x->res[1] = 0;          /* mode 0: upload the identification from the MTA */
            x->res[2] = 0;
            x->res[3] = 0;
            put32(x->res + 4, id->len);
            res_ok(x, 8);
            return;
        }
    }
    res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
}

static void do_upload(annfw_xcp_t *x, uint8_t ext, uint32_t off, uint8_t n)
{
    uint8_t e;
    if (n == 0u || n > x->cfg.max_cto - 1u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    e = check_range(x, ext, off, n);
    if (e) {
        res_err(x, e);
        return;
    }
    memcpy(x->res + 1, addr_of(x, ext, off), n);
    x->mta_ext = ext;
    x->mta = off + n;
    x->mta_valid = 1;
    res_ok(x, (uint8_t)(1u + n));
}

/* One whole download of n bytes at (ext, off) from src: range-checked, then one write call. */
static void apply_write(annfw_xcp_t *x, uint8_t ext, uint32_t off, const uint8_t *src, uint32_t n)
{
    const annfw_xcp_segment_t *s = &x->cfg.seg[ext];
    int r = s->write(s->ctx, off, src, n);
    if (r != 0) {
        res_err(x, (uint8_t)(r > 0 && r < 256 ? r : ANNFW_XCP_ERR_GENERIC));
        return;
    }
    x->mta_ext = ext;
    x->mta = off + n;
    x->mta_valid = 1;
    res_ok(x, 1);
}

/* 0, or why n bytes cannot be written at (ext, off) */
static uint8_t check_write(const annfw_xcp_t *x, uint8_t ext, uint32_t off, uint32_t n)
{
    uint8_t e;
    if (n == 0u || n > ANNFW_XCP_DOWNLOAD_MAX) return ANNFW_XCP_ERR_OUT_OF_RANGE;
    e = check_range(x, ext, off, n);
    if (e) return e;
    if (ext >= x->cfg.n_seg || x->cfg.seg[ext].write == NULL) return ANNFW_XCP_ERR_ACCESS_DENIED;
    return 0;
}

static void cmd_download(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    const uint32_t per = (uint32_t)x->cfg.max_cto - 2u;   /* data bytes in one DOWNLOAD */
    uint8_t n, e;
    if (len < 2u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (!x->mta_valid) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    n = p[1];
    e = check_write(x, x->mta_ext, x->mta, n);
    if (e) {
        res_err(x, e);
        return;
    }
    if (n <= per) {
        if (len < 2u + n) {
            res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
            return;
        }
        memcpy(x->dl_buf, p + 2, n);
        apply_write(x, x->mta_ext, x->mta, x->dl_buf, n);
        return;
    }
    /* master block mode: this packet carries the first MAX_CTO - 2 bytes, DOWNLOAD_NEXT the rest */
    if (len < 2u + per) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    memcpy(x->dl_buf, p + 2, per);
    x->dl_total = n;
    x->dl_have = per;
    x->dl_active = 1;               /* no response until the last DOWNLOAD_NEXT */
}

static void cmd_download_next(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    const uint32_t per = (uint32_t)x->cfg.max_cto - 2u;
    uint32_t left, take;
    if (!x->dl_active) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    left = x->dl_total - x->dl_have;
    if (len < 2u || p[1] != left) {
        x->dl_active = 0;
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        x->res[2] = (uint8_t)left;  /* the number of elements expected */
        x->res_len = 3;
        return;
    }
    take = left < per ? left : per;
    if (len < 2u + take) {
        x->dl_active = 0;
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    memcpy(x->dl_buf + x->dl_have, p + 2, take);
    x->dl_have += take;
    if (x->dl_have == x->dl_total) {
        x->dl_active = 0;
        apply_write(x, x->mta_ext, x->mta, x->dl_buf, x->dl_total);
    }
}

static void cmd_download_max(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    const uint32_t n = (uint32_t)x->cfg.max_cto - 1u;
    uint8_t e;
    if (len < 1u + n) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (!x->mta_valid) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    e = check_write(x, x->mta_ext, x->mta, n);
    if (e) {
        res_err(x, e);
        return;
    }
    memcpy(x->dl_buf, p + 1, n);
    apply_write(x, x->mta_ext, x->mta, x->dl_buf, n);
}

static void cmd_short_download(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint8_t n, e, ext;
    uint32_t off;
    if (len < 8u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    n = p[1];
    ext = p[3];
    off = get32(p + 4);
    if (n > x->cfg.max_cto - 8u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    if (len < 8u + n) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    e = check_write(x, ext, off, n);
    if (e) {
        res_err(x, e);
        return;
    }
    memcpy(x->dl_buf, p + 8, n);
    apply_write(x, ext, off, x->dl_buf, n);
}

static void cmd_build_checksum(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint32_t n;
    uint8_t e;
    if (len < 8u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (!x->mta_valid) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    n = get32(p + 4);
    if (n == 0u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    e = check_range(x, x->mta_ext, x->mta, n);
    if (e) {
        res_err(x, e);
        return;
    }
    x->ck_active = 1;               /* annfw_xcp_next_packet runs it, chunk by chunk, then answers */
    x->ck_ext = x->mta_ext;
    x->ck_off = x->mta;
    x->ck_left = n;
    x->ck_crc = 0;
    x->mta += n;
}

static void checksum_step(annfw_xcp_t *x)
{
    uint32_t n = x->ck_left < ANNFW_XCP_CHECKSUM_CHUNK ? x->ck_left : ANNFW_XCP_CHECKSUM_CHUNK;
    x->ck_crc = annfw_xcp_crc32(x->ck_crc, addr_of(x, x->ck_ext, x->ck_off), n);
    x->ck_off += n;
    x->ck_left -= n;
    if (x->ck_left == 0u) {
        x->ck_active = 0;
        x->res[1] = ANNFW_XCP_CRC_32;
        x->res[2] = 0;
        x->res[3] = 0;
        put32(x->res + 4, x->ck_crc);
        res_ok(x, 8);
    }
}

/* the DAQ list of a command's word at p (bytes 2..3), or NULL after an error response */
static annfw_xcp_daq_t *daq_arg(annfw_xcp_t *x, const uint8_t *p, uint16_t len, uint16_t need)
{
    uint16_t n;
    if (len < need) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return NULL;
    }
    n = get16(p + 2);
    if (n >= x->n_daq) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return NULL;
    }
    return &x->daq[n];
}

static void cmd_alloc_daq(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint16_t n, i;
    if (len < 4u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (x->daq_state != 0u) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    n = get16(p + 2);
    if (n > ANNFW_XCP_MAX_DAQ) {
        res_err(x, ANNFW_XCP_ERR_MEMORY_OVERFLOW);
        return;
    }
    x->n_daq = (uint8_t)n;
    for (i = 0; i < n; i++) {
        x->daq[i].event = NO_EVENT;
        x->daq[i].prescaler = 1;
    }
    x->daq_state = 1;
    res_ok(x, 1);
}

static void cmd_alloc_odt(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d;
    uint8_t n;
    if (len >= 5u && x->daq_state != 1u && x->daq_state != 2u) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    d = daq_arg(x, p, len, 5u);
    if (d == NULL) return;
    n = p[4];
    if (d->n_odt != 0u) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    if ((uint32_t)x->n_odt_used + n > ANNFW_XCP_MAX_ODT) {
        res_err(x, ANNFW_XCP_ERR_MEMORY_OVERFLOW);
        return;
    }
    d->first_odt = x->n_odt_used;
    d->n_odt = n;
    x->n_odt_used = (uint8_t)(x->n_odt_used + n);
    x->daq_state = 2;
    res_ok(x, 1);
}

static void cmd_alloc_odt_entry(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d;
    annfw_xcp_odt_t *o;
    uint8_t n;
    if (len >= 6u && x->daq_state != 2u && x->daq_state != 3u) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    d = daq_arg(x, p, len, 6u);
    if (d == NULL) return;
    if (p[4] >= d->n_odt) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    o = &x->odt[d->first_odt + p[4]];
    n = p[5];
    if (o->alloc != 0u) {             /* entries of this ODT already allocated */
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    if ((uint32_t)x->n_entry_used + n > ANNFW_XCP_MAX_ENTRIES) {
        res_err(x, ANNFW_XCP_ERR_MEMORY_OVERFLOW);
        return;
    }
    o->first = x->n_entry_used;
    o->n = n;
    o->alloc = 1;
    o->bytes = 0;
    x->n_entry_used = (uint16_t)(x->n_entry_used + n);
    x->daq_state = 3;
    res_ok(x, 1);
}

static void cmd_set_daq_ptr(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d = daq_arg(x, p, len, 6u);
    if (d == NULL) return;
    if (d->running) {
        res_err(x, ANNFW_XCP_ERR_DAQ_ACTIVE);
        return;
    }
    if (p[4] >= d->n_odt || p[5] >= x->odt[d->first_odt + p[4]].n) {
        x->ptr_valid = 0;
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    x->ptr_daq = (uint8_t)(d - x->daq);
    x->ptr_odt = p[4];
    x->ptr_entry = p[5];
    x->ptr_valid = 1;
    res_ok(x, 1);
}

static void cmd_write_daq(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d;
    annfw_xcp_odt_t *o;
    annfw_xcp_entry_t *en;
    uint8_t size, ext, e;
    uint32_t off;
    if (len < 8u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (!x->ptr_valid) {
        res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        return;
    }
    d = &x->daq[x->ptr_daq];
    o = &x->odt[d->first_odt + x->ptr_odt];
    if (d->running) {
        res_err(x, ANNFW_XCP_ERR_DAQ_ACTIVE);
        return;
    }
    size = p[2];
    ext = p[3];
    off = get32(p + 4);
    if (p[1] != 0xFFu || size == 0u || size > ANNFW_XCP_MAX_ENTRY_SIZE || ext >= x->cfg.n_seg ||
        x->ptr_entry >= o->n) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    e = check_range(x, ext, off, size);
    if (e) {
        res_err(x, e);
        return;
    }
    en = &x->entry[o->first + x->ptr_entry];
    o->bytes = (uint16_t)(o->bytes - en->size + size);
    en->ptr = addr_of(x, ext, off);
    en->size = size;
    en->ext = ext;
    x->ptr_entry++;                 /* the DAQ pointer moves to the next entry */
    res_ok(x, 1);
}

static void cmd_clear_daq_list(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d = daq_arg(x, p, len, 4u);
    uint8_t o;
    if (d == NULL) return;
    d->running = 0;
    d->selected = 0;
    publish_masks(x);
    for (o = 0; o < d->n_odt; o++) {
        annfw_xcp_odt_t *od = &x->odt[d->first_odt + o];
        memset(&x->entry[od->first], 0, od->n * sizeof x->entry[0]);
        od->bytes = 0;
    }
    res_ok(x, 1);
}

static void cmd_set_daq_list_mode(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d = daq_arg(x, p, len, 8u);
    uint16_t ev;
    if (d == NULL) return;
    if (d->running) {
        res_err(x, ANNFW_XCP_ERR_DAQ_ACTIVE);
        return;
    }
    if ((p[1] & ~MODE_TIMESTAMP) != 0u) {   /* alternating, STIM, DTO_CTR, PID_OFF: not supported */
        res_err(x, ANNFW_XCP_ERR_MODE_NOT_VALID);
        return;
    }
    ev = get16(p + 4);
    if (ev >= ANNFW_XCP_N_EVENTS || p[6] == 0u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    d->mode = p[1];
    d->event = ev;
    d->prescaler = p[6];
    d->priority = p[7];
    res_ok(x, 1);
}

static void cmd_get_daq_list_mode(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    const annfw_xcp_daq_t *d = daq_arg(x, p, len, 4u);
    if (d == NULL) return;
    x->res[1] = (uint8_t)((d->mode & MODE_TIMESTAMP) | (d->running ? 0x40u : 0u) | (d->selected ? 0x01u : 0u));
    x->res[2] = 0;
    x->res[3] = 0;
    put16(x->res + 4, d->event);
    x->res[6] = d->prescaler;
    x->res[7] = d->priority;
    res_ok(x, 8);
}

static void cmd_start_stop_daq_list(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    annfw_xcp_daq_t *d = daq_arg(x, p, len, 4u);
    uint8_t e;
    if (d == NULL) return;
    if (p[1] > 2u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    if (p[1] == 0u) {
        d->running = 0;
        d->selected = 0;
        publish_masks(x);
    } else {
        if (!d->running) {
            e = prepare_list(x, d);
            if (e) {
                res_err(x, e);
                return;
            }
        }
        if (p[1] == 1u) {
            d->pre_cnt = 0;
            d->running = 1;
            publish_masks(x);
        } else {
            d->selected = 1;
        }
    }
    x->res[1] = d->first_odt;       /* FIRST_PID: absolute ODT numbers */
    res_ok(x, 2);
}

static void cmd_start_stop_synch(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint8_t i;
    if (len < 2u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    if (p[1] > 2u) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    if (p[1] == 0u) {
        stop_all(x);
    } else {
        for (i = 0; i < x->n_daq; i++) {
            annfw_xcp_daq_t *d = &x->daq[i];
            if (!d->selected) continue;
            d->selected = 0;
            if (p[1] == 1u && !d->running) {
                d->pre_cnt = 0;
                d->running = 1;
            } else if (p[1] == 2u) {
                d->running = 0;
            }
        }
        publish_masks(x);
    }
    res_ok(x, 1);
}

static void cmd_get_daq_event_info(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint16_t ev;
    const xcp_event_info_t *e;
    if (len < 4u) {
        res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        return;
    }
    ev = get16(p + 2);
    if (ev >= ANNFW_XCP_N_EVENTS) {
        res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        return;
    }
    e = &xcp_events[ev];
    x->res[1] = 0x04u | 0x40u;      /* DAQ, consistency DAQ (a list's sample is queued whole) */
    x->res[2] = (uint8_t)ANNFW_XCP_MAX_DAQ;
    x->res[3] = (uint8_t)strlen(e->name);
    x->res[4] = e->cycle;
    x->res[5] = e->unit;
    x->res[6] = e->priority;
    x->mta_ext = (uint8_t)(EXT_NAMES + ev);   /* the name, by UPLOAD */
    x->mta = 0;
    x->mta_valid = 1;
    res_ok(x, 7);
}

/* ------------------------------------------------------------------ API */

int annfw_xcp_init(annfw_xcp_t *x, const annfw_xcp_cfg_t *cfg)
{
    const uint16_t one = 1u;
    uint8_t i;
    memset(x, 0, sizeof *x);
    if (*(const uint8_t *)&one != 1u) return -1;   /* DAQ samples are copied in native (Intel) order */
    if (cfg->n_seg == 0u || cfg->n_seg > ANNFW_XCP_MAX_SEGMENTS || cfg->n_ids > ANNFW_XCP_MAX_IDS ||
        cfg->max_cto < 8u || cfg->max_dto < 8u ||
        (cfg->ts_bytes != 0u && cfg->ts_bytes != 4u)) {
        return -1;
    }
#if ANNFW_XCP_MAX_CTO_BUF < 255u
    if (cfg->max_cto > ANNFW_XCP_MAX_CTO_BUF) return -1;
#endif
    for (i = 0; i < cfg->n_seg; i++) {
        if (cfg->seg[i].base == NULL && cfg->seg[i].size > 0u) return -1;
    }
    x->cfg = *cfg;
    for (i = 0; i < cfg->n_seg; i++) {
        if (x->cfg.seg[i].base == NULL) x->cfg.seg[i].base = (const uint8_t *)"";   /* an empty segment */
    }
    return 0;
}

void annfw_xcp_reset_session(annfw_xcp_t *x)
{
    free_daq(x);
    x->connected = 0;
    x->mta_valid = 0;
    x->dl_active = 0;
    x->ck_active = 0;
    x->res_len = 0;
    x->ev_len = 0;
}

void annfw_xcp_rx_cto(annfw_xcp_t *x, const uint8_t *p, uint16_t len)
{
    uint8_t cmd;
    if (len == 0u || p == NULL) return;
    cmd = p[0];
    if (!x->connected && cmd != ANNFW_XCP_CMD_CONNECT) return;   /* the standard: silence */
    if (len > x->cfg.max_cto) len = x->cfg.max_cto;              /* bytes beyond MAX_CTO are padding */
    x->rx_cmds++;
    if (x->ck_active) {
        if (cmd != ANNFW_XCP_CMD_SYNCH) {
            res_err(x, ANNFW_XCP_ERR_CMD_BUSY);
            return;
        }
        x->ck_active = 0;
    }
    if (x->dl_active && cmd != ANNFW_XCP_CMD_DOWNLOAD_NEXT) x->dl_active = 0;   /* block abandoned */
    switch (cmd) {
    case ANNFW_XCP_CMD_CONNECT: cmd_connect(x, p, len); break;
    case ANNFW_XCP_CMD_DISCONNECT:
        annfw_xcp_reset_session(x);
        res_ok(x, 1);
        break;
    case ANNFW_XCP_CMD_GET_STATUS:
        x->res[1] = any_running(x) ? 0x40u : 0u;   /* SESSION_STATUS: DAQ_RUNNING */
        x->res[2] = 0;                             /* no resource protected */
        x->res[3] = 0;
        put16(x->res + 4, 0);
        res_ok(x, 6);
        break;
    case ANNFW_XCP_CMD_SYNCH: res_err(x, ANNFW_XCP_ERR_CMD_SYNCH); break;
    case ANNFW_XCP_CMD_GET_COMM_MODE_INFO: {
        const uint32_t per = (uint32_t)x->cfg.max_cto - 2u;
        const uint32_t bs = (ANNFW_XCP_DOWNLOAD_MAX + per - 1u) / per;
        x->res[1] = 0;
        x->res[2] = 0x01u;          /* COMM_MODE_OPTIONAL: master block mode */
        x->res[3] = 0;
        x->res[4] = (uint8_t)(bs > 255u ? 255u : bs);   /* MAX_BS */
        x->res[5] = 0;              /* MIN_ST */
        x->res[6] = 0;              /* QUEUE_SIZE */
        x->res[7] = 0x10u;          /* driver version 1.0 */
        res_ok(x, 8);
        break;
    }
    case ANNFW_XCP_CMD_GET_ID: cmd_get_id(x, p, len); break;
    case ANNFW_XCP_CMD_SET_MTA:
        if (len < 8u) {
            res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        } else if (p[3] >= x->cfg.n_seg) {
            res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        } else {
            x->mta_ext = p[3];
            x->mta = get32(p + 4);
            x->mta_valid = 1;
            res_ok(x, 1);
        }
        break;
    case ANNFW_XCP_CMD_UPLOAD:
        if (len < 2u) {
            res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        } else if (!x->mta_valid) {
            res_err(x, ANNFW_XCP_ERR_SEQUENCE);
        } else {
            do_upload(x, x->mta_ext, x->mta, p[1]);
        }
        break;
    case ANNFW_XCP_CMD_SHORT_UPLOAD:
        if (len < 8u) {
            res_err(x, ANNFW_XCP_ERR_CMD_SYNTAX);
        } else if (p[3] >= x->cfg.n_seg) {
            res_err(x, ANNFW_XCP_ERR_OUT_OF_RANGE);
        } else {
            do_upload(x, p[3], get32(p + 4), p[1]);
        }
        break;
    case ANNFW_XCP_CMD_BUILD_CHECKSUM: cmd_build_checksum(x, p, len); break;
    case ANNFW_XCP_CMD_DOWNLOAD: cmd_download(x, p, len); break;
    case ANNFW_XCP_CMD_DOWNLOAD_NEXT: cmd_download_next(x, p, len); break;
    case ANNFW_XCP_CMD_DOWNLOAD_MAX: cmd_download_max(x, p, len); break;
    case ANNFW_XCP_CMD_SHORT_DOWNLOAD: cmd_short_download(x, p, len); break;
    case ANNFW_XCP_CMD_CLEAR_DAQ_LIST: cmd_clear_daq_list(x, p, len); break;
    case ANNFW_XCP_CMD_SET_DAQ_PTR: cmd_set_daq_ptr(x, p, len); break;
    case ANNFW_XCP_CMD_WRITE_DAQ: cmd_write_daq(x, p, len); break;
    case ANNFW_XCP_CMD_SET_DAQ_LIST_MODE: cmd_set_daq_list_mode(x, p, len); break;
    case ANNFW_XCP_CMD_GET_DAQ_LIST_MODE: cmd_get_daq_list_mode(x, p, len); break;
    case ANNFW_XCP_CMD_START_STOP_DAQ_LIST: cmd_start_stop_daq_list(x, p, len); break;
    case ANNFW_XCP_CMD_START_STOP_SYNCH: cmd_start_stop_synch(x, p, len); break;
    case ANNFW_XCP_CMD_GET_DAQ_CLOCK:
        if (x->cfg.now_us == NULL) {
            res_err(x, ANNFW_XCP_ERR_CMD_UNKNOWN);
        } else {
            x->res[1] = 0;
            x->res[2] = 0;
            x->res[3] = 0;
            put32(x->res + 4, x->cfg.now_us(x->cfg.clock_ctx));
            res_ok(x, 8);
        }
        break;
    case ANNFW_XCP_CMD_GET_DAQ_PROCESSOR_INFO:
        /* DAQ_PROPERTIES: dynamic, prescaler, timestamps, overload indication by event packet */
        x->res[1] = (uint8_t)(0x01u | 0x02u | (x->cfg.ts_bytes ? 0x10u : 0u) | 0x80u);
        put16(x->res + 2, ANNFW_XCP_MAX_DAQ);
        put16(x->res + 4, ANNFW_XCP_N_EVENTS);
        x->res[6] = 0;              /* MIN_DAQ: no predefined lists */
        x->res[7] = 0;              /* DAQ_KEY_BYTE: absolute ODT numbers, ext may differ per entry */
        res_ok(x, 8);
        break;
    case ANNFW_XCP_CMD_GET_DAQ_RESOLUTION_INFO:
        x->res[1] = 1;              /* granularity DAQ: bytes */
        x->res[2] = (uint8_t)ANNFW_XCP_MAX_ENTRY_SIZE;
        x->res[3] = 1;
        x->res[4] = 0;              /* no STIM */
        x->res[5] = (uint8_t)(x->cfg.ts_bytes ? (0x30u | x->cfg.ts_bytes) : 0u);   /* 1 us, 4 bytes, not fixed */
        put16(x->res + 6, 1);       /* TIMESTAMP_TICKS */
        res_ok(x, 8);
        break;
    case ANNFW_XCP_CMD_GET_DAQ_EVENT_INFO: cmd_get_daq_event_info(x, p, len); break;
    case ANNFW_XCP_CMD_FREE_DAQ:
        free_daq(x);
        res_ok(x, 1);
        break;
    case ANNFW_XCP_CMD_ALLOC_DAQ: cmd_alloc_daq(x, p, len); break;
    case ANNFW_XCP_CMD_ALLOC_ODT: cmd_alloc_odt(x, p, len); break;
    case ANNFW_XCP_CMD_ALLOC_ODT_ENTRY: cmd_alloc_odt_entry(x, p, len); break;
    default: res_err(x, ANNFW_XCP_ERR_CMD_UNKNOWN); break;
    }
}

/* One sample of list d into queue q: every ODT as [len u16][PID][timestamp?][entries], the
 * whole sample in one contiguous reservation (all of it or, on a full queue, none). */
/* n 4-byte words from the addresses s[0 .. n) to p: four at a time (one LDM of the addresses, then a load and a
 * store each, unaligned ones on Cortex-M3/M4/M7; byte accesses where the core has none). */
static uint8_t *copy_words(uint8_t *p, const uint8_t *const *s, uint32_t n)
{
    for (; n >= 4u; n -= 4u, s += 4, p += 16) {
        const uint8_t *a = s[0], *b = s[1], *c = s[2], *d = s[3];
        uint32_t va, vb, vc, vd;
        memcpy(&va, a, 4);
        memcpy(&vb, b, 4);
        memcpy(&vc, c, 4);
        memcpy(&vd, d, 4);
        memcpy(p, &va, 4);
        memcpy(p + 4, &vb, 4);
        memcpy(p + 8, &vc, 4);
        memcpy(p + 12, &vd, 4);
    }
    for (; n > 0u; n--, s++, p += 4) memcpy(p, *s, 4);
    return p;
}

/* One sample of list d into queue q: per ODT its packet length (u16), the PID, [the first: the timestamp],
 * the entries' bytes.  The event context's only work, so it is kept short: the packet lengths, the all-words
 * flags and the entries' addresses in one array are set at start (prepare_list); a word entry costs about
 * four instructions (copy_words). */
static uint8_t *reserve(annfw_xcp_queue_t *q, uint32_t need)
{
    const uint32_t h = q->head, t = q->tail;
    if (h >= t) {
        if (QB - h > need || (QB - h == need && t != 0u)) return q->buf + h;
        if (t > need) {
            if (QB - h >= 2u) {
                q->buf[h] = 0;      /* wrap marker: the reader goes on at 0 */
                q->buf[h + 1u] = 0;
            }
            return q->buf;
        }
    } else if (t - h > need) {
        return q->buf + h;
    }
    q->overloads++;
    return NULL;
}

/* An ODT with entries of other sizes (out of line: the event's common case, all words, stays short). */
static XCP_NOINLINE uint8_t *put_entries(const annfw_xcp_t *x, const annfw_xcp_odt_t *o, uint8_t *p)
{
    const annfw_xcp_entry_t *e, *e_end;
    e = x->entry + o->first;
    e_end = e + o->n;
    for (; e < e_end; e++) {
        switch (e->size) {
        case 4: memcpy(p, e->ptr, 4); break;
        case 8: memcpy(p, e->ptr, 8); break;
        case 2: memcpy(p, e->ptr, 2); break;
        case 1: *p = *e->ptr; break;
        default: {
            uint8_t b;
            for (b = 0; b < e->size; b++) p[b] = e->ptr[b];
            break;
        }
        }
        p += e->size;
    }
    return p;
}

static XCP_NOINLINE void daq_sample(const annfw_xcp_t *x, annfw_xcp_queue_t *q, annfw_xcp_daq_t *d,
                                    uint32_t t_us)
{
    uint8_t *p, *start;
    const annfw_xcp_odt_t *o, *o_end;
    uint32_t pid;
    start = p = reserve(q, d->sample_bytes);
    if (p == NULL) return;
    pid = d->first_odt;
    o = x->odt + pid;
    o_end = o + d->n_odt;
    p[0] = (uint8_t)o->plen;
    p[1] = (uint8_t)(o->plen >> 8);
    p[2] = (uint8_t)pid;
    p += 3;
    if (d->mode & MODE_TIMESTAMP) {
        memcpy(p, &t_us, 4);        /* native order: little-endian (annfw_xcp_init checks) */
        p += 4;
    }
    for (;;) {
        p = o->words ? copy_words(p, x->src + o->first, o->n) : put_entries(x, o, p);
        if (++o == o_end) break;
        pid++;
        p[0] = (uint8_t)o->plen;
        p[1] = (uint8_t)(o->plen >> 8);
        p[2] = (uint8_t)pid;
        p += 3;
    }
    XCP_BARRIER();
    {
        const uint32_t pos = (uint32_t)(start - q->buf) + d->sample_bytes;
        q->head = pos == QB ? 0u : pos;
    }
}

/* daq_sample for a list of words with a timestamp (d->words), the common case: the ODT headers precomputed
 * (hdr), one sample is its reservation, 3 header bytes and the copies per ODT, the timestamp. */
static void sample_words(const annfw_xcp_t *x, annfw_xcp_queue_t *q, annfw_xcp_daq_t *d, uint32_t t_us)
{
    const annfw_xcp_odt_t *o = x->odt + d->first_odt;
    const annfw_xcp_odt_t *const o_end = o + d->n_odt;
    uint8_t *const start = reserve(q, d->sample_bytes);
    uint8_t *p = start;
    uint32_t h;
    if (p == NULL) return;
    h = o->hdr;
    p[0] = (uint8_t)h;
    p[1] = (uint8_t)(h >> 8);
    p[2] = (uint8_t)(h >> 16);
    memcpy(p + 3, &t_us, 4);        /* native order: little-endian (annfw_xcp_init checks) */
    p = copy_words(p + 7, x->src + o->first, h >> 24);
    while (++o < o_end) {
        h = o->hdr;
        p[0] = (uint8_t)h;
        p[1] = (uint8_t)(h >> 8);
        p[2] = (uint8_t)(h >> 16);
        p = copy_words(p + 3, x->src + o->first, h >> 24);
    }
    XCP_BARRIER();
    {
        const uint32_t pos = (uint32_t)(start - q->buf) + d->sample_bytes;
        q->head = pos == QB ? 0u : pos;
    }
}

/* Every list running on event ev: the general path (several lists, several ODTs, other entry sizes, a
 * prescaler, the queue's wrap or overload). */
static XCP_NOINLINE void event_lists(annfw_xcp_t *x, uint8_t ev, uint32_t t_us)
{
    uint32_t m;
    annfw_xcp_daq_t *d;
    m = x->ev_mask[ev];
    for (d = x->daq; m != 0u; d++, m >>= 1) {
        if (!(m & 1u)) continue;
        if (d->prescaler > 1u) {
            if (++d->pre_cnt < d->prescaler) continue;
            d->pre_cnt = 0;
        }
        if (d->words) {
            sample_words(x, &x->q[ev], d, t_us);
        } else {
            daq_sample(x, &x->q[ev], d, t_us);
        }
    }
}

void annfw_xcp_event(annfw_xcp_t *x, uint8_t ev, uint32_t t_us)
{
    const annfw_xcp_fast_t *f;
    if (ev >= ANNFW_XCP_N_EVENTS) return;
    f = &x->fast[ev];
    if (f->on) {
        /* the short path (publish_masks): the same bytes as sample_words */
        annfw_xcp_queue_t *const q = f->q;
        const uint32_t need = f->need, hdr = f->hdr, n4 = f->n4, n1 = f->n1;
        const uint8_t *const *s = f->src;   /* all of f in registers first: f is not needed again */
        const uint32_t h = q->head, t = q->tail;
        uint32_t pos = h;
        if (h >= t) {
            if (QB - h <= need) {
                if (QB - h == need && t != 0u) {
                    /* fits exactly before the end */
                } else if (t > need) {
                    if (QB - h >= 2u) {
                        q->buf[h] = 0;      /* wrap marker: the reader goes on at 0 */
                        q->buf[h + 1u] = 0;
                    }
                    pos = 0;
                } else {
                    q->overloads++;
                    return;
                }
            }
        } else if (t - h <= need) {
            q->overloads++;
            return;
        }
        {
            uint8_t *p = q->buf + pos;
            uint32_t k;
            /* the 3 header bytes as one word, its 4th byte then overwritten by the timestamp (a sample is
             * at least 7 bytes) */
            memcpy(p, &hdr, 4);
            memcpy(p + 3, &t_us, 4);
            for (p += 7, k = n4; k != 0u; k--, s += 4, p += 16) {
                const uint8_t *a = s[0], *b = s[1], *c = s[2], *d = s[3];
                uint32_t va, vb, vc, vd;
                memcpy(&va, a, 4);
                memcpy(&vb, b, 4);
                memcpy(&vc, c, 4);
                memcpy(&vd, d, 4);
                memcpy(p, &va, 4);
                memcpy(p + 4, &vb, 4);
                memcpy(p + 8, &vc, 4);
                memcpy(p + 12, &vd, 4);
            }
            for (k = n1; k != 0u; k--, s++, p += 4) memcpy(p, *s, 4);
        }
        XCP_BARRIER();
        pos += need;
        q->head = pos == QB ? 0u : pos;
        return;
    }
    event_lists(x, ev, t_us);
}

/* The next DAQ packet of queue q into dst, or 0. */
static uint16_t pop_dto(annfw_xcp_queue_t *q, uint8_t *dst, uint16_t cap)
{
    uint32_t t = q->tail;
    const uint32_t h = q->head;
    uint32_t n;
    if (t == h) return 0;
    if (QB - t < 2u || (q->buf[t] == 0u && q->buf[t + 1u] == 0u)) {
        t = 0;                      /* wrap */
        if (t == h) {
            q->tail = 0;
            return 0;
        }
    }
    XCP_BARRIER();
    n = (uint32_t)q->buf[t] | ((uint32_t)q->buf[t + 1u] << 8);
    if (n <= cap) memcpy(dst, q->buf + t + 2u, n);
    t += 2u + n;
    XCP_BARRIER();
    q->tail = t >= QB ? 0u : t;
    return (uint16_t)(n <= cap ? n : 0u);
}

uint16_t annfw_xcp_next_packet(annfw_xcp_t *x, uint8_t *dst, uint16_t cap)
{
    uint8_t i;
    if (x->ck_active) checksum_step(x);
    if (x->res_len) {
        uint16_t n = x->res_len;
        if (n > cap) n = cap;
        memcpy(dst, x->res, n);
        x->res_len = 0;
        return n;
    }
    if (!x->connected || cap < 2u) return 0;
    for (i = 0; i < ANNFW_XCP_N_EVENTS; i++) {
        annfw_xcp_queue_t *q = &x->q[i];
        const uint32_t ov = q->overloads;
        if (ov != q->overloads_seen) {
            q->overloads_seen = ov;
            dst[0] = ANNFW_XCP_PID_EV;
            dst[1] = ANNFW_XCP_EV_DAQ_OVERLOAD;
            return 2;
        }
    }
    for (i = 0; i < ANNFW_XCP_N_EVENTS; i++) {
        const uint8_t k = (uint8_t)((x->next_q + i) % ANNFW_XCP_N_EVENTS);
        uint16_t n = pop_dto(&x->q[k], dst, cap);
        if (n) {
            x->next_q = (uint8_t)((k + 1u) % ANNFW_XCP_N_EVENTS);
            return n;
        }
    }
    return 0;
}

uint32_t annfw_xcp_overloads(const annfw_xcp_t *x, uint8_t ev)
{
    return ev < ANNFW_XCP_N_EVENTS ? x->q[ev].overloads : 0u;
}

int annfw_xcp_pending(const annfw_xcp_t *x)
{
    return x->ck_active != 0u;
}

int annfw_xcp_connected(const annfw_xcp_t *x)
{
    return x->connected != 0u;
}
