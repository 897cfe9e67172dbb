/*
 * annfw link layer: framing (COBS + CRC-32/ISO-HDLC), CAN segmentation,
 * dispatch to application callbacks, link watchdog.
 *
 * The wire protocol is specified in docs/hil-protocol.md.
 *
 * Integer-only C99, no malloc, no mutable globals: all state lives in an
 * annfw_link_t that the firmware owns and passes by pointer.  The link
 * reaches the hardware only through annfw_link_hal_t (bytes out on a UART,
 * frames out on CAN); bytes and frames in are pushed by the firmware's
 * receive path (ISR ring buffer drain, DMA or poll) with annfw_link_rx_bytes()
 * and annfw_link_rx_can().  Call every annfw_link_* function of one link from
 * a single execution context (e.g. the main loop), or guard them.
 *
 * Compile-time configuration (define before including, or with -D):
 *   ANNFW_LINK_MAX_PAYLOAD   largest payload in bytes      (default 120)
 *   ANNFW_LINK_ENABLE_UART   UART framing compiled in     (default 1)
 *   ANNFW_LINK_ENABLE_CAN    CAN segmentation compiled in (default 1)
 *   ANNFW_LINK_WATCHDOG_MS   default link watchdog        (default 100)
 *   ANNFW_LINK_MAX_IO        values per PIL step/result   (default 12)
 */
#ifndef ANNFW_LINK_H
#define ANNFW_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define ANNFW_LINK_PROTOCOL_VERSION 2u

#ifndef ANNFW_LINK_MAX_PAYLOAD
#define ANNFW_LINK_MAX_PAYLOAD 120u
#endif
#ifndef ANNFW_LINK_ENABLE_UART
#define ANNFW_LINK_ENABLE_UART 1
#endif
#ifndef ANNFW_LINK_ENABLE_CAN
#define ANNFW_LINK_ENABLE_CAN 1
#endif
#ifndef ANNFW_LINK_WATCHDOG_MS
#define ANNFW_LINK_WATCHDOG_MS 100u
#endif

#define ANNFW_LINK_HEADER_LEN 3u
#define ANNFW_LINK_CRC_LEN 4u
#define ANNFW_LINK_MAX_RAW (ANNFW_LINK_HEADER_LEN + ANNFW_LINK_MAX_PAYLOAD + ANNFW_LINK_CRC_LEN)
/* COBS block of the largest raw frame (the delimiter is not stored) */
#define ANNFW_LINK_MAX_BLOCK (ANNFW_LINK_MAX_RAW + ANNFW_LINK_MAX_RAW / 254u + 1u)
/* PIL_STEP/PIL_RESULT/SETPOINT/TELEMETRY values; the IDENTITY's declared I/O stays <= 12.
 * A firmware may raise it (e.g. the simulated drive's period records, 22) within the payload. */
#ifndef ANNFW_LINK_MAX_IO
#define ANNFW_LINK_MAX_IO 12u
#endif
#if 4u + 4u * ANNFW_LINK_MAX_IO > ANNFW_LINK_MAX_PAYLOAD
#error "ANNFW_LINK_MAX_IO does not fit ANNFW_LINK_MAX_PAYLOAD"
#endif
#define ANNFW_LINK_FW_VERSION_LEN 16u

/* Message types; bit 7 set = sent by the target. */
enum {
    ANNFW_MSG_HELLO = 0x01,
    ANNFW_MSG_MODE_SET = 0x02,
    ANNFW_MSG_PIL_STEP = 0x03,
    ANNFW_MSG_SETPOINT = 0x04,
    ANNFW_MSG_PARAM_GET = 0x05,
    ANNFW_MSG_PARAM_SET = 0x06,
    ANNFW_MSG_STATUS_GET = 0x07,
    ANNFW_MSG_HEARTBEAT = 0x08,
    ANNFW_MSG_IDENTITY = 0x81,
    ANNFW_MSG_MODE_ACK = 0x82,
    ANNFW_MSG_PIL_RESULT = 0x83,
    ANNFW_MSG_TELEMETRY = 0x84,
    ANNFW_MSG_PARAM_VALUE = 0x85,
    ANNFW_MSG_STATUS = 0x87,
    ANNFW_MSG_HEARTBEAT_ACK = 0x88,
    ANNFW_MSG_STATUS_EVENT = 0x89, /* unsolicited STATUS, e.g. watchdog expiry */
    ANNFW_MSG_NACK = 0xFF
};

enum { ANNFW_MODE_IDLE = 0, ANNFW_MODE_PIL = 1, ANNFW_MODE_STREAM = 2 };

/* Result codes carried in MODE_ACK, PARAM_VALUE and NACK. */
enum {
    ANNFW_OK = 0,
    ANNFW_ERR_UNKNOWN_TYPE = 1,
    ANNFW_ERR_BAD_LENGTH = 2,
    ANNFW_ERR_WRONG_MODE = 3,
    ANNFW_ERR_BAD_PARAM = 4,
    ANNFW_ERR_REJECTED = 5,
    ANNFW_ERR_BUSY = 6,
    /* protocol 2: a frame arrived damaged (UART: COBS, length, CRC or overflow; CAN: segment
     * lost or check failed); NACKed at once so the host re-sends without waiting out a timeout */
    ANNFW_ERR_BAD_FRAME = 7,
    /* protocol 2: an empty MODE_SET/PIL_STEP/PARAM_GET/PARAM_SET asks for the cached reply of
     * that seq again; the target does not hold it (the request never arrived): send it whole */
    ANNFW_ERR_NOT_CACHED = 8
};

/* Link fault bits (bits 16..31 of STATUS.faults belong to the application). */
#define ANNFW_FAULT_WATCHDOG 0x0001u
#define ANNFW_FAULT_RX_OVERFLOW 0x0002u
#define ANNFW_FAULT_RX_CRC 0x0004u
#define ANNFW_FAULT_TX_FAILED 0x0008u

/* Parameters the link itself owns (ids 0xF0..0xFF are reserved for it). */
#define ANNFW_PARAM_WATCHDOG_MS 0xF0u

/* Ports a message can arrive on / be sent to. */
enum { ANNFW_PORT_UART = 0, ANNFW_PORT_CAN = 1 };

/* One PIL/telemetry signal format, packed like the wire byte: bit 7 signed,
 * bits 6..5 width (0 = 8, 1 = 16, 2 = 32 bits), bits 4..0 fractional bits. */
typedef uint8_t annfw_link_iofmt_t;
#define ANNFW_IOFMT(is_signed, width_code, frac) \
    ((annfw_link_iofmt_t)(((is_signed) ? 0x80u : 0u) | ((unsigned)(width_code) << 5) | ((unsigned)(frac) & 0x1Fu)))

/* What the firmware was generated from; answered to HELLO. */
typedef struct {
    const char *fw_version;         /* up to 16 characters */
    const uint8_t *model_sha256;    /* 32 bytes */
    const uint8_t *board_sha256;    /* 32 bytes */
    uint8_t n_inputs;               /* PIL_STEP input count, <= 12 */
    uint8_t n_outputs;              /* PIL_RESULT output count, <= 12 */
    const annfw_link_iofmt_t *formats; /* n_inputs then n_outputs entries */
} annfw_link_identity_t;

/* Hardware seam.  Either function may be NULL when that port is absent. */
typedef struct {
    /* Write len bytes to the UART (blocking or into a TX ring/DMA). */
    void (*uart_write)(void *ctx, const uint8_t *data, uint16_t len);
    /* Queue one classic CAN frame with an 11-bit id; return 0 on success. */
    int (*can_send)(void *ctx, uint16_t id, const uint8_t *data, uint8_t dlc);
    void *ctx;
} annfw_link_hal_t;

/*
 * Application seam: the composed firmware provides these.  Any pointer may
 * be NULL; the link then answers NACK(UNKNOWN_TYPE) (or a neutral default
 * for faults/watchdog).  All return an ANNFW_OK / ANNFW_ERR_* code.
 */
typedef struct {
    /* Identity answered to HELLO and announced at boot. */
    const annfw_link_identity_t *(*identity)(void *ctx);
    /* Enter mode (IDLE/PIL/STREAM); may refuse with ANNFW_ERR_REJECTED. */
    uint8_t (*set_mode)(void *ctx, uint8_t mode);
    /* One PIL step: inputs in, up to ANNFW_LINK_MAX_IO outputs out. */
    uint8_t (*pil_step)(void *ctx, uint32_t step, const int32_t *in, uint8_t n_in,
                        int32_t *out, uint8_t *n_out);
    /* New references in stream mode. */
    uint8_t (*setpoint)(void *ctx, const int32_t *values, uint8_t n);
    uint8_t (*param_get)(void *ctx, uint8_t id, int32_t *value);
    /* Set a parameter; *applied is the value in force afterwards (after clamping). */
    uint8_t (*param_set)(void *ctx, uint8_t id, int32_t value, int32_t *applied);
    /* Application fault bits (placed in bits 16..31 of STATUS.faults). */
    uint16_t (*faults)(void *ctx);
    /* The link went quiet in PIL/STREAM: coast now (all switches off). */
    void (*watchdog_expired)(void *ctx);
    void *ctx;
} annfw_link_app_t;

typedef struct {
    uint32_t rx_frames;      /* valid frames/messages received */
    uint32_t rx_crc_errors;  /* UART CRC failures + CAN segmented-check failures */
    uint32_t rx_cobs_errors; /* malformed COBS / bad length / malformed CAN */
    uint32_t rx_overflows;   /* blocks longer than the largest frame */
    uint32_t rx_lost;        /* gaps in the host's sequence numbers */
    uint32_t rx_duplicates;  /* retried requests answered from the cache */
    uint32_t rx_stale;       /* late requests (seq behind the last one) dropped unexecuted */
    uint32_t tx_frames;      /* messages sent */
    uint32_t tx_errors;      /* HAL send failures */
} annfw_link_counters_t;

typedef struct {
    const annfw_link_hal_t *hal;
    const annfw_link_app_t *app;
    annfw_link_counters_t cnt;
    uint32_t uptime_ms;
    uint32_t quiet_ms;
    uint32_t watchdog_ms;
    uint16_t faults;        /* link fault bits, latched */
    uint16_t tx_seq;        /* seq of unsolicited messages */
    uint16_t last_rx_seq;   /* last new request seq from the host */
    uint16_t req_seq;       /* request answered by the cached response */
    uint8_t req_type;
    uint8_t resp_type;
    uint8_t resp_len;
    uint8_t resp_valid;
    uint8_t have_rx_seq;
    uint8_t mode;
    uint8_t node;           /* CAN node id 0..7 */
    uint8_t port;           /* where unsolicited messages go */
    uint8_t resp[ANNFW_LINK_MAX_PAYLOAD]; /* last response payload (retry cache) */
#if ANNFW_LINK_ENABLE_UART
    uint16_t rx_len;
    uint8_t rx_overflow;
    uint8_t rx_buf[ANNFW_LINK_MAX_BLOCK];
    uint8_t tx_buf[ANNFW_LINK_MAX_BLOCK + 2u]; /* block, delimiter, a second delimiter */
#endif
#if ANNFW_LINK_ENABLE_CAN
    uint8_t can_active;
    uint8_t can_type;
    uint8_t can_seq;
    uint8_t can_next;
    uint8_t can_need;       /* payload length of the message being reassembled */
    uint8_t can_have;
    uint8_t can_buf[ANNFW_LINK_MAX_PAYLOAD + 4u];
#endif
} annfw_link_t;

/* ---- codec primitives (also used by the tests and the fuzz driver) ---- */

/* CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init/xorout 0xFFFFFFFF.
 * Start with crc = 0; pass the previous result to continue. */
uint32_t annfw_crc32(uint32_t crc, const uint8_t *data, size_t len);
/* COBS-encode src into dst (capacity dst_cap); returns length or 0 if it does not fit. */
size_t annfw_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);
/* COBS-decode a block (no delimiter); dst may equal src.  Returns the
 * decoded length, or (size_t)-1 when the block is malformed. */
size_t annfw_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);
/* Encode one whole UART frame (COBS block + 0x00) into dst; returns length or 0. */
size_t annfw_link_encode_frame(uint8_t type, uint16_t seq, const uint8_t *payload,
                               uint8_t len, uint8_t *dst, size_t dst_cap);

/* ---- link ---- */

/* port: where unsolicited messages go until the host talks on another one. */
void annfw_link_init(annfw_link_t *l, const annfw_link_hal_t *hal, const annfw_link_app_t *app,
                     uint8_t node, uint8_t port);
/* Announce the identity unsolicited (call once after boot: the host sees a reset). */
void annfw_link_announce(annfw_link_t *l);
/* Feed received UART bytes (any chunking). */
void annfw_link_rx_bytes(annfw_link_t *l, const uint8_t *data, size_t len);
/* Feed one received CAN frame (frames not addressed to this node are ignored). */
void annfw_link_rx_can(annfw_link_t *l, uint32_t id, uint8_t is_extended, const uint8_t *data,
                       uint8_t dlc);
/* Advance the link clock; runs the watchdog.  Call from the control loop. */
void annfw_link_tick(annfw_link_t *l, uint32_t elapsed_ms);
/* Send TELEMETRY (stream mode); returns 0 on success. */
int annfw_link_send_telemetry(annfw_link_t *l, uint32_t tick, const int32_t *values, uint8_t n);
/* Send any message with the link's next unsolicited seq; returns 0 on success. */
int annfw_link_send(annfw_link_t *l, uint8_t type, const uint8_t *payload, uint8_t len);
uint8_t annfw_link_mode(const annfw_link_t *l);
uint32_t annfw_link_faults(const annfw_link_t *l);

#ifdef __cplusplus
}
#endif

#endif /* ANNFW_LINK_H */
