/*
 * annfw_xcp.h - an XCP slave (ASAM MCD-1 XCP 1.x protocol layer), transport independent.
 *
 * docs/xcp.md has the command list, the error codes, the address map and the sizes.
 *
 *   annfw_xcp_t x;                                  state: one struct, owned by the firmware
 *   annfw_xcp_init(&x, &cfg);                       segments, MAX_CTO/MAX_DTO of the transport
 *   annfw_xcp_rx_cto(&x, pkt, len);                 one command packet in (transport header stripped)
 *   annfw_xcp_event(&x, ev, t_us);                  from the event's own context (control step, ...)
 *   n = annfw_xcp_next_packet(&x, buf, cap);        main loop: the next packet out (RES/ERR, EV, DAQ)
 *
 * Contexts: annfw_xcp_rx_cto and annfw_xcp_next_packet run in one context (the main loop);
 * annfw_xcp_event(x, ev, ...) in the context of event ev (one context per event, which may
 * preempt the main loop).  Each event has its own single-producer/single-consumer queue, so
 * the event side never waits and never locks: it only copies the ODT entries of the DAQ
 * lists started on it into its queue (bounded: the entries of those lists), or counts an
 * overload when the queue is full.  The DAQ configuration is only changed while the lists
 * concerned are stopped (the commands refuse otherwise, ERR_DAQ_ACTIVE).
 *
 * Memory: static, sized by the ANNFW_XCP_* macros below (annfw_xcp_cfg.h, generated with the
 * board's firmware, sets them; -D overrides).  No malloc, no recursion, integer only, C99.
 * Byte order: Intel.  DAQ samples are copied in the target's native order, so the target
 * must be little-endian (x86, Cortex-M): annfw_xcp_init refuses a big-endian one.
 * The structs are declared "struct tag {...}; typedef struct tag name;": the A2L generator's
 * layout reader (codegen/c_layout.py) lays out only the "typedef struct {...} name;" form of
 * the drive's headers.
 */
#ifndef ANNFW_XCP_H
#define ANNFW_XCP_H

#include <stddef.h>
#include <stdint.h>

#include "annfw_xcp_cfg.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------ sizes (defaults) */
#ifndef ANNFW_XCP_MAX_CTO_BUF      /* the largest MAX_CTO any transport of this build uses */
#define ANNFW_XCP_MAX_CTO_BUF 255u
#endif
#ifndef ANNFW_XCP_MAX_DAQ          /* dynamic DAQ lists (<= 16) */
#define ANNFW_XCP_MAX_DAQ 4u
#endif
#ifndef ANNFW_XCP_MAX_ODT          /* ODTs of all lists together (<= 252: absolute ODT numbers are PIDs) */
#define ANNFW_XCP_MAX_ODT 16u
#endif
#ifndef ANNFW_XCP_MAX_ENTRIES      /* ODT entries of all ODTs together */
#define ANNFW_XCP_MAX_ENTRIES 64u
#endif
#ifndef ANNFW_XCP_MAX_ENTRY_SIZE   /* MAX_ODT_ENTRY_SIZE_DAQ, bytes */
#define ANNFW_XCP_MAX_ENTRY_SIZE 8u
#endif
#ifndef ANNFW_XCP_QUEUE_BYTES      /* the DTO queue of each event */
#define ANNFW_XCP_QUEUE_BYTES 4096u
#endif
#ifndef ANNFW_XCP_DOWNLOAD_MAX     /* the largest DOWNLOAD (with DOWNLOAD_NEXT), applied with one write */
#define ANNFW_XCP_DOWNLOAD_MAX 256u
#endif
#ifndef ANNFW_XCP_CHECKSUM_CHUNK   /* BUILD_CHECKSUM bytes per annfw_xcp_next_packet call */
#define ANNFW_XCP_CHECKSUM_CHUNK 256u
#endif
#ifndef ANNFW_XCP_MAX_SEGMENTS     /* address extensions 0 .. ANNFW_XCP_MAX_SEGMENTS - 1 */
#define ANNFW_XCP_MAX_SEGMENTS 3u
#endif
#ifndef ANNFW_XCP_N_EVENTS
#define ANNFW_XCP_N_EVENTS 2u
#endif
#ifndef ANNFW_XCP_EVENTS           /* {name, cycle, time unit code, priority} per event channel */
#define ANNFW_XCP_EVENTS {{"control", 25u, 5u, 0u}, {"commutation", 5u, 5u, 1u}}
#endif

#if ANNFW_XCP_MAX_DAQ > 16u || ANNFW_XCP_MAX_DAQ < 1u
#error "ANNFW_XCP_MAX_DAQ must be 1..16"
#endif
#if ANNFW_XCP_MAX_ODT > 252u || ANNFW_XCP_MAX_ODT < 1u
#error "ANNFW_XCP_MAX_ODT must be 1..252"
#endif
#if ANNFW_XCP_MAX_ENTRIES > 65535u || ANNFW_XCP_QUEUE_BYTES > 65535u || ANNFW_XCP_QUEUE_BYTES < 64u
#error "ANNFW_XCP_MAX_ENTRIES and ANNFW_XCP_QUEUE_BYTES must fit 16 bits (queue >= 64)"
#endif
#if ANNFW_XCP_MAX_CTO_BUF < 8u || ANNFW_XCP_MAX_CTO_BUF > 255u
#error "ANNFW_XCP_MAX_CTO_BUF must be 8..255"
#endif
#if ANNFW_XCP_MAX_ENTRY_SIZE < 1u || ANNFW_XCP_MAX_ENTRY_SIZE > 255u
#error "ANNFW_XCP_MAX_ENTRY_SIZE must be 1..255"
#endif
#if ANNFW_XCP_N_EVENTS < 1u || ANNFW_XCP_N_EVENTS > 8u
#error "ANNFW_XCP_N_EVENTS must be 1..8"
#endif

/* ------------------------------------------------------------------ protocol constants */
enum {
    ANNFW_XCP_CMD_CONNECT = 0xFF, ANNFW_XCP_CMD_DISCONNECT = 0xFE, ANNFW_XCP_CMD_GET_STATUS = 0xFD,
    ANNFW_XCP_CMD_SYNCH = 0xFC, ANNFW_XCP_CMD_GET_COMM_MODE_INFO = 0xFB, ANNFW_XCP_CMD_GET_ID = 0xFA,
    ANNFW_XCP_CMD_SET_MTA = 0xF6, ANNFW_XCP_CMD_UPLOAD = 0xF5, ANNFW_XCP_CMD_SHORT_UPLOAD = 0xF4,
    ANNFW_XCP_CMD_BUILD_CHECKSUM = 0xF3, ANNFW_XCP_CMD_DOWNLOAD = 0xF0, ANNFW_XCP_CMD_DOWNLOAD_NEXT = 0xEF,
    ANNFW_XCP_CMD_DOWNLOAD_MAX = 0xEE, ANNFW_XCP_CMD_SHORT_DOWNLOAD = 0xED,
    ANNFW_XCP_CMD_CLEAR_DAQ_LIST = 0xE3, ANNFW_XCP_CMD_SET_DAQ_PTR = 0xE2, ANNFW_XCP_CMD_WRITE_DAQ = 0xE1,
    ANNFW_XCP_CMD_SET_DAQ_LIST_MODE = 0xE0, ANNFW_XCP_CMD_GET_DAQ_LIST_MODE = 0xDF,
    ANNFW_XCP_CMD_START_STOP_DAQ_LIST = 0xDE, ANNFW_XCP_CMD_START_STOP_SYNCH = 0xDD,
    ANNFW_XCP_CMD_GET_DAQ_CLOCK = 0xDC, ANNFW_XCP_CMD_GET_DAQ_PROCESSOR_INFO = 0xDA,
    ANNFW_XCP_CMD_GET_DAQ_RESOLUTION_INFO = 0xD9, ANNFW_XCP_CMD_GET_DAQ_EVENT_INFO = 0xD7,
    ANNFW_XCP_CMD_FREE_DAQ = 0xD6, ANNFW_XCP_CMD_ALLOC_DAQ = 0xD5, ANNFW_XCP_CMD_ALLOC_ODT = 0xD4,
    ANNFW_XCP_CMD_ALLOC_ODT_ENTRY = 0xD3
};

/* error codes (the standard's) */
enum {
    ANNFW_XCP_ERR_CMD_SYNCH = 0x00, ANNFW_XCP_ERR_CMD_BUSY = 0x10, ANNFW_XCP_ERR_DAQ_ACTIVE = 0x11,
    ANNFW_XCP_ERR_CMD_UNKNOWN = 0x20, ANNFW_XCP_ERR_CMD_SYNTAX = 0x21, ANNFW_XCP_ERR_OUT_OF_RANGE = 0x22,
    ANNFW_XCP_ERR_WRITE_PROTECTED = 0x23, ANNFW_XCP_ERR_ACCESS_DENIED = 0x24,
    ANNFW_XCP_ERR_MODE_NOT_VALID = 0x27, ANNFW_XCP_ERR_SEQUENCE = 0x29, ANNFW_XCP_ERR_DAQ_CONFIG = 0x2A,
    ANNFW_XCP_ERR_MEMORY_OVERFLOW = 0x30, ANNFW_XCP_ERR_GENERIC = 0x31
};

#define ANNFW_XCP_PID_RES 0xFFu
#define ANNFW_XCP_PID_ERR 0xFEu
#define ANNFW_XCP_PID_EV  0xFDu
#define ANNFW_XCP_EV_DAQ_OVERLOAD 0x09u
#define ANNFW_XCP_CRC_32 0x09u     /* BUILD_CHECKSUM type */

/* ------------------------------------------------------------------ configuration */

/* A memory segment = one address extension; addresses are byte offsets in it.  write == NULL:
 * read-only (DOWNLOAD refused with ERR_ACCESS_DENIED).  write(ctx, off, src, len) applies a
 * whole, range-checked download (off + len <= size) and returns 0 or an XCP error code
 * (e.g. ANNFW_XCP_ERR_OUT_OF_RANGE), leaving the segment unchanged on error. */
typedef int (*annfw_xcp_write_fn)(void *ctx, uint32_t off, const uint8_t *src, uint32_t len);

struct annfw_xcp_segment_s {
    const uint8_t *base;
    uint32_t size;
    annfw_xcp_write_fn write;
    void *ctx;
};
typedef struct annfw_xcp_segment_s annfw_xcp_segment_t;

/* The identification ROM (ext 2 in annfw's address map): GET_ID types answered from it by
 * upload, {type, ext, offset, length}; length 0: the type is not available. */
struct annfw_xcp_id_s {
    uint8_t type;
    uint8_t ext;
    uint32_t off;
    uint32_t len;
};
typedef struct annfw_xcp_id_s annfw_xcp_id_t;

#define ANNFW_XCP_MAX_IDS 4u

struct annfw_xcp_cfg_s {
    annfw_xcp_segment_t seg[ANNFW_XCP_MAX_SEGMENTS];
    uint8_t n_seg;
    annfw_xcp_id_t ids[ANNFW_XCP_MAX_IDS];
    uint8_t n_ids;
    uint8_t max_cto;               /* of the transport: 8 (CAN) .. ANNFW_XCP_MAX_CTO_BUF */
    uint16_t max_dto;              /* of the transport: 8 .. 65535 */
    uint8_t ts_bytes;              /* DAQ timestamp size: 4 (1 us units) */
    uint32_t (*now_us)(void *ctx); /* GET_DAQ_CLOCK (NULL: not available) */
    void *clock_ctx;
};
typedef struct annfw_xcp_cfg_s annfw_xcp_cfg_t;

/* ------------------------------------------------------------------ state */

struct annfw_xcp_entry_s {
    const uint8_t *ptr;            /* the entry's first byte (NULL: not written yet) */
    uint8_t size;
    uint8_t ext;                   /* as written (GET is not implemented; kept for clarity) */
};
typedef struct annfw_xcp_entry_s annfw_xcp_entry_t;

struct annfw_xcp_odt_s {
    uint16_t first;                /* first entry in annfw_xcp_t.entry */
    uint8_t n;
    uint8_t alloc;                 /* its entries are allocated */
    uint16_t bytes;                /* data bytes of the entries */
    uint8_t words;                 /* set at start: every entry 4 bytes (the event's word-copy loop) */
    uint16_t plen;                 /* set at start: its packet's length (PID, timestamp, data) */
    uint32_t hdr;                  /* set at start: plen | PID << 16 | entries << 24 (the word path) */
};
typedef struct annfw_xcp_odt_s annfw_xcp_odt_t;

struct annfw_xcp_daq_s {
    uint8_t first_odt;             /* = its first PID (absolute ODT numbers) */
    uint8_t n_odt;
    uint8_t mode;                  /* SET_DAQ_LIST_MODE bits: 0x10 timestamp */
    uint8_t prescaler;             /* 1..255 */
    uint8_t pre_cnt;               /* written by the event context only */
    uint8_t priority;
    uint8_t selected, running;
    uint16_t event;                /* 0xFFFF: not set */
    uint16_t sample_bytes;         /* queue bytes of one sample (set at start) */
    uint8_t words;                 /* set at start: every entry of every ODT 4 bytes */
};
typedef struct annfw_xcp_daq_s annfw_xcp_daq_t;

struct annfw_xcp_queue_s {
    volatile uint32_t head;        /* written by the event context (one aligned store) */
    volatile uint32_t tail;        /* written by the main loop (one aligned store) */
    volatile uint32_t overloads;   /* samples dropped for a full queue (event context) */
    uint16_t rd_left;              /* main loop: packets of the sample being sent ... */
    uint32_t overloads_seen;       /* main loop: overloads already reported */
    uint8_t buf[ANNFW_XCP_QUEUE_BYTES];
};
typedef struct annfw_xcp_queue_s annfw_xcp_queue_t;

/* The event's short path (annfw_xcp_event), set by the main loop with the event's mask: the one running list
 * when it is one ODT of 4-byte entries with a timestamp and no prescaler. */
struct annfw_xcp_fast_s {
    volatile uint32_t on;          /* 0: the general path */
    uint32_t need;                 /* queue bytes of a sample */
    uint32_t hdr;                  /* its first 3 bytes: packet length (u16), PID */
    const uint8_t *const *src;     /* the entries' addresses: */
    uint32_t n4;                   /* groups of four, */
    uint32_t n1;                   /* then single ones */
    annfw_xcp_queue_t *q;          /* the event's queue */
    uint32_t pad;                  /* (8 words: the event indexes it with one shift) */
};
typedef struct annfw_xcp_fast_s annfw_xcp_fast_t;

struct annfw_xcp_s {
    annfw_xcp_cfg_t cfg;
    uint8_t connected;
    uint8_t daq_state;             /* allocation sequence: 0 freed, 1 lists, 2 ODTs, 3 entries */
    uint8_t n_daq;
    uint8_t n_odt_used;
    uint16_t n_entry_used;
    /* MTA: extension (public segments, then one internal segment per event name) and offset */
    uint8_t mta_ext;
    uint8_t mta_valid;
    uint32_t mta;
    /* DAQ pointer */
    uint8_t ptr_valid;
    uint8_t ptr_daq, ptr_odt, ptr_entry;
    /* DOWNLOAD block in progress */
    uint32_t dl_total, dl_have;
    uint8_t dl_active;
    /* BUILD_CHECKSUM in progress (annfw_xcp_next_packet advances it) */
    uint8_t ck_active;
    uint32_t ck_left, ck_crc, ck_off;
    uint8_t ck_ext;
    /* the pending response */
    uint8_t res_len;
    uint8_t res[ANNFW_XCP_MAX_CTO_BUF];
    uint8_t ev_len;
    uint8_t ev[8];
    uint8_t next_q;                /* round robin over the event queues */
    uint32_t rx_cmds, rx_errors;   /* commands taken, commands answered with ERR */
    volatile uint16_t ev_mask[ANNFW_XCP_N_EVENTS];   /* running DAQ lists per event (bit = list) */
    annfw_xcp_fast_t fast[ANNFW_XCP_N_EVENTS];       /* per event, published with its mask */
    annfw_xcp_daq_t daq[ANNFW_XCP_MAX_DAQ];
    annfw_xcp_odt_t odt[ANNFW_XCP_MAX_ODT];
    annfw_xcp_entry_t entry[ANNFW_XCP_MAX_ENTRIES];
    const uint8_t *src[ANNFW_XCP_MAX_ENTRIES];       /* set at start: entry[i].ptr, contiguous for the event */
    uint8_t dl_buf[ANNFW_XCP_DOWNLOAD_MAX];
    annfw_xcp_queue_t q[ANNFW_XCP_N_EVENTS];
};
typedef struct annfw_xcp_s annfw_xcp_t;

/* ------------------------------------------------------------------ API */

/* 0, or -1 for a bad configuration (no segment, MAX_CTO/MAX_DTO out of range, a big-endian
 * target). */
int annfw_xcp_init(annfw_xcp_t *x, const annfw_xcp_cfg_t *cfg);

/* Back to "not connected": DAQ stopped and freed, queues flushed, nothing pending (what
 * DISCONNECT does; a port calls it when its transport connection closes). */
void annfw_xcp_reset_session(annfw_xcp_t *x);

/* One command packet (PID first, no transport header).  Queues at most one response; a
 * packet before CONNECT (other than CONNECT) is ignored, as the standard says. */
void annfw_xcp_rx_cto(annfw_xcp_t *x, const uint8_t *pkt, uint16_t len);

/* Event channel ev happened at t_us (the DAQ timestamp, 1 us ticks): samples of the DAQ lists
 * started on it go into its queue.  Call from the event's context only. */
void annfw_xcp_event(annfw_xcp_t *x, uint8_t ev, uint32_t t_us);

/* The next packet to send, copied to dst (cap >= MAX_DTO and >= MAX_CTO); returns its length,
 * 0 when there is nothing.  Responses first, then events, then DAQ packets.  Also advances a
 * BUILD_CHECKSUM in progress by ANNFW_XCP_CHECKSUM_CHUNK bytes.  Main loop. */
uint16_t annfw_xcp_next_packet(annfw_xcp_t *x, uint8_t *dst, uint16_t cap);

/* Nonzero while work is under way that annfw_xcp_next_packet advances without a packet to show yet
 * (a BUILD_CHECKSUM): call it again soon rather than waiting for input. */
int annfw_xcp_pending(const annfw_xcp_t *x);

/* Counters for the port and the tests. */
uint32_t annfw_xcp_overloads(const annfw_xcp_t *x, uint8_t ev);
int annfw_xcp_connected(const annfw_xcp_t *x);

/* CRC-32 (XCP_CRC_32: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF), chained:
 * crc = annfw_xcp_crc32(0, a, n); crc = annfw_xcp_crc32(crc, b, m). */
uint32_t annfw_xcp_crc32(uint32_t crc, const uint8_t *p, uint32_t n);

#ifdef __cplusplus
}
#endif

#endif /* ANNFW_XCP_H */
