/*
 * annfw link layer, see annfw_link.h and docs/hil-protocol.md.
 * Integer-only C99, no malloc, no mutable globals.
 */
#include "annfw_link.h"

#if ANNFW_LINK_MAX_PAYLOAD > 255u || ANNFW_LINK_MAX_PAYLOAD < 108u
#error "ANNFW_LINK_MAX_PAYLOAD must be 108..255 (an IDENTITY takes up to 108 bytes)"
#endif

#define CAN_DIR_BIT 0x400u
#define CAN_PCI_SINGLE 0x00u
#define CAN_PCI_FIRST 0x40u
#define CAN_PCI_CONS 0x80u
#define CAN_SINGLE_MAX 6u

/* ------------------------------------------------------------ CRC-32 */

static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u,
    0x4DB26158u, 0x5005713Cu, 0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu,
    0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};

uint32_t annfw_crc32(uint32_t crc, const uint8_t *data, size_t len)
{
    uint32_t c = crc ^ 0xFFFFFFFFu;
    size_t i;
    for (i = 0; i < len; i++) {
        c ^= data[i];
        c = (c >> 4) ^ crc_nibble[c & 0xFu];
        c = (c >> 4) ^ crc_nibble[c & 0xFu];
    }
    return c ^ 0xFFFFFFFFu;
}

/* ------------------------------------------------------------ COBS */

/* Streaming COBS encoder writing into a bounded buffer. */
typedef struct {
    uint8_t *dst;
    size_t cap;
    size_t out;     /* next write position */
    size_t code_at; /* position of the pending code byte */
    uint8_t code;
    uint8_t fail;
} cobs_enc_t;

static void cobs_begin(cobs_enc_t *e, uint8_t *dst, size_t cap)
{
    e->dst = dst;
    e->cap = cap;
    e->code_at = 0;
    e->out = 1;
    e->code = 1;
    e->fail = (uint8_t)(cap == 0u);
}

static void cobs_put(cobs_enc_t *e, uint8_t b)
{
    if (e->fail) {
        return;
    }
    if (b == 0u) {
        e->dst[e->code_at] = e->code;
        e->code_at = e->out;
        e->out++;
        e->code = 1;
    } else {
        if (e->out >= e->cap) {
            e->fail = 1;
            return;
        }
        e->dst[e->out] = b;
        e->out++;
        e->code++;
        if (e->code == 0xFFu) {
            e->dst[e->code_at] = e->code;
            e->code_at = e->out;
            e->out++;
            e->code = 1;
        }
    }
    if (e->out > e->cap) {
        e->fail = 1;
    }
}

/* Finish; returns the block length or 0 on overflow. */
static size_t cobs_end(cobs_enc_t *e)
{
    if (e->fail || e->code_at >= e->cap) {
        return 0;
    }
    e->dst[e->code_at] = e->code;
    return e->out;
}

static void cobs_put_n(cobs_enc_t *e, const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        cobs_put(e, p[i]);
    }
}

size_t annfw_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap)
{
    cobs_enc_t e;
    cobs_begin(&e, dst, dst_cap);
    cobs_put_n(&e, src, len);
    return cobs_end(&e);
}

size_t annfw_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap)
{
    size_t in = 0;
    size_t out = 0;
    if (len == 0u) {
        return (size_t)-1;
    }
    while (in < len) {
        uint8_t code = src[in];
        size_t i;
        if (code == 0u || (size_t)code > len - in) {
            return (size_t)-1;
        }
        in++;
        for (i = 1; i < code; i++) {
            uint8_t b = src[in];
            if (b == 0u || out >= dst_cap) {
                return (size_t)-1;
            }
            dst[out] = b;
            out++;
            in++;
        }
        if (code != 0xFFu && in < len) {
            if (out >= dst_cap) {
                return (size_t)-1;
            }
            dst[out] = 0;
            out++;
        }
    }
    return out;
}

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

#if ANNFW_LINK_ENABLE_UART
static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)((unsigned)p[0] | ((unsigned)p[1] << 8));
}
#endif

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* Two's complement without implementation-defined conversions. */
static int32_t u32_to_i32(uint32_t u)
{
    if (u <= 0x7FFFFFFFu) {
        return (int32_t)u;
    }
    return (int32_t)(u - 0x80000000u) - (int32_t)0x40000000 - (int32_t)0x40000000;
}

static uint32_t i32_to_u32(int32_t v)
{
    return (uint32_t)v; /* well defined: modulo 2^32 */
}

size_t annfw_link_encode_frame(uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t len,
                               uint8_t *dst, size_t dst_cap)
{
    uint8_t hdr[ANNFW_LINK_HEADER_LEN];
    uint8_t crc_le[4];
    uint32_t crc;
    cobs_enc_t e;
    size_t n;
    if (dst_cap < 2u || len > ANNFW_LINK_MAX_PAYLOAD) {
        return 0;
    }
    hdr[0] = type;
    put_u16(&hdr[1], seq);
    crc = annfw_crc32(0, hdr, sizeof hdr);
    crc = annfw_crc32(crc, payload, len);
    put_u32(crc_le, crc);
    cobs_begin(&e, dst, dst_cap - 1u);
    cobs_put_n(&e, hdr, sizeof hdr);
    cobs_put_n(&e, payload, len);
    cobs_put_n(&e, crc_le, sizeof crc_le);
    n = cobs_end(&e);
    if (n == 0u) {
        return 0;
    }
    dst[n] = 0;
    return n + 1u;
}

/* ------------------------------------------------------------ transmit */

#if ANNFW_LINK_ENABLE_CAN
static int can_send_msg(annfw_link_t *l, uint8_t type, uint16_t seq, const uint8_t *p, uint8_t len)
{
    uint8_t f[8];
    uint16_t id;
    uint8_t s8 = (uint8_t)(seq & 0xFFu);
    uint8_t crc_le[4];
    uint8_t k;
    size_t pos;
    size_t total;
    if (l->hal == NULL || l->hal->can_send == NULL) {
        return -1;
    }
    id = (uint16_t)(((type & 0x80u) ? CAN_DIR_BIT : 0u) | ((unsigned)(l->node & 7u) << 7) |
                    (type & 0x7Fu));
    f[0] = s8;
    if (len <= CAN_SINGLE_MAX) {
        uint8_t i;
        f[1] = CAN_PCI_SINGLE;
        for (i = 0; i < len; i++) {
            f[2u + i] = p[i];
        }
        return l->hal->can_send(l->hal->ctx, id, f, (uint8_t)(2u + len));
    }
    {
        uint8_t chk_hdr[2];
        uint32_t crc;
        chk_hdr[0] = type;
        chk_hdr[1] = s8;
        crc = annfw_crc32(annfw_crc32(0, chk_hdr, 2), p, len);
        put_u32(crc_le, crc);
    }
    total = (size_t)len + 4u;
    /* byte i of the stream: payload then check */
    f[1] = CAN_PCI_FIRST;
    f[2] = len;
    for (pos = 0; pos < 5u; pos++) {
        f[3u + pos] = p[pos]; /* len > 6, so the first 5 bytes are payload */
    }
    if (l->hal->can_send(l->hal->ctx, id, f, 8) != 0) {
        return -1;
    }
    k = 1;
    while (pos < total) {
        uint8_t n = 0;
        f[1] = (uint8_t)(CAN_PCI_CONS | k);
        while (n < 6u && pos < total) {
            f[2u + n] = (pos < len) ? p[pos] : crc_le[pos - len];
            n++;
            pos++;
        }
        if (l->hal->can_send(l->hal->ctx, id, f, (uint8_t)(2u + n)) != 0) {
            return -1;
        }
        k++;
    }
    return 0;
}
#endif

static int send_msg(annfw_link_t *l, uint8_t port, uint8_t type, uint16_t seq, const uint8_t *p,
                    uint8_t len)
{
    int rc = -1;
#if ANNFW_LINK_ENABLE_UART
    if (port == ANNFW_PORT_UART && l->hal != NULL && l->hal->uart_write != NULL) {
        size_t n = annfw_link_encode_frame(type, seq, p, len, l->tx_buf, sizeof l->tx_buf - 1u);
        if (n > 0u) {
            /* a second delimiter (an empty block, ignored): a delimiter lost on the line then
             * costs only its own frame, at once, not a silence until the next frame */
            l->tx_buf[n] = 0u;
            l->hal->uart_write(l->hal->ctx, l->tx_buf, (uint16_t)(n + 1u));
            rc = 0;
        }
    }
#endif
#if ANNFW_LINK_ENABLE_CAN
    if (port == ANNFW_PORT_CAN) {
        rc = can_send_msg(l, type, seq, p, len);
    }
#endif
    (void)port;
    if (rc == 0) {
        l->cnt.tx_frames++;
    } else {
        l->cnt.tx_errors++;
        l->faults = (uint16_t)(l->faults | ANNFW_FAULT_TX_FAILED);
    }
    return rc;
}

int annfw_link_send(annfw_link_t *l, uint8_t type, const uint8_t *payload, uint8_t len)
{
    uint16_t seq = l->tx_seq;
    l->tx_seq = (uint16_t)(l->tx_seq + 1u);
    return send_msg(l, l->port, type, seq, payload, len);
}

int annfw_link_send_telemetry(annfw_link_t *l, uint32_t tick, const int32_t *values, uint8_t n)
{
    uint8_t p[4u + 4u * ANNFW_LINK_MAX_IO];
    uint8_t i;
    if (n > ANNFW_LINK_MAX_IO) {
        return -1;
    }
    put_u32(p, tick);
    for (i = 0; i < n; i++) {
        put_u32(&p[4u + 4u * i], i32_to_u32(values[i]));
    }
    return annfw_link_send(l, ANNFW_MSG_TELEMETRY, p, (uint8_t)(4u + 4u * n));
}

/* ------------------------------------------------------------ dispatch */

static uint8_t build_identity(annfw_link_t *l, uint8_t *r, uint8_t announce)
{
    const annfw_link_identity_t *id;
    uint8_t i;
    uint8_t n;
    r[0] = (uint8_t)ANNFW_LINK_PROTOCOL_VERSION;
    r[1] = announce;
    for (i = 2; i < 2u + ANNFW_LINK_FW_VERSION_LEN + 64u + 2u; i++) {
        r[i] = 0;
    }
    id = (l->app != NULL && l->app->identity != NULL) ? l->app->identity(l->app->ctx) : NULL;
    if (id == NULL) {
        return (uint8_t)(2u + ANNFW_LINK_FW_VERSION_LEN + 64u + 2u);
    }
    if (id->fw_version != NULL) {
        for (i = 0; i < ANNFW_LINK_FW_VERSION_LEN && id->fw_version[i] != '\0'; i++) {
            r[2u + i] = (uint8_t)id->fw_version[i];
        }
    }
    for (i = 0; i < 32u; i++) {
        r[2u + ANNFW_LINK_FW_VERSION_LEN + i] = id->model_sha256 ? id->model_sha256[i] : 0u;
        r[2u + ANNFW_LINK_FW_VERSION_LEN + 32u + i] = id->board_sha256 ? id->board_sha256[i] : 0u;
    }
    {
        /* the IDENTITY declares at most 12 inputs and 12 outputs whatever ANNFW_LINK_MAX_IO */
        uint8_t n_in = id->n_inputs > 12u ? (uint8_t)12u : id->n_inputs;
        uint8_t n_out = id->n_outputs > 12u ? (uint8_t)12u : id->n_outputs;
        uint8_t base = (uint8_t)(2u + ANNFW_LINK_FW_VERSION_LEN + 64u);
        if (id->formats == NULL) {
            n_in = 0;
            n_out = 0;
        }
        r[base] = n_in;
        r[base + 1u] = n_out;
        n = (uint8_t)(n_in + n_out);
        for (i = 0; i < n; i++) {
            r[base + 2u + i] = id->formats[i];
        }
        return (uint8_t)(base + 2u + n);
    }
}

void annfw_link_announce(annfw_link_t *l)
{
    uint8_t r[ANNFW_LINK_MAX_PAYLOAD];
    uint8_t n = build_identity(l, r, 1u);
    (void)annfw_link_send(l, ANNFW_MSG_IDENTITY, r, n);
}

uint32_t annfw_link_faults(const annfw_link_t *l)
{
    uint32_t app = 0;
    if (l->app != NULL && l->app->faults != NULL) {
        app = l->app->faults(l->app->ctx);
    }
    return (uint32_t)l->faults | (app << 16);
}

uint8_t annfw_link_mode(const annfw_link_t *l)
{
    return l->mode;
}

static uint8_t build_status(annfw_link_t *l, uint8_t *r)
{
    uint32_t errs = l->cnt.rx_crc_errors + l->cnt.rx_cobs_errors + l->cnt.rx_overflows;
    r[0] = l->mode;
    put_u32(&r[1], annfw_link_faults(l));
    put_u32(&r[5], l->uptime_ms);
    put_u32(&r[9], l->cnt.rx_frames);
    put_u16(&r[13], (uint16_t)(errs > 0xFFFFu ? 0xFFFFu : errs));
    put_u16(&r[15], (uint16_t)(l->cnt.rx_lost > 0xFFFFu ? 0xFFFFu : l->cnt.rx_lost));
    return 17u;
}

static uint8_t nack(uint8_t *r, uint8_t *rtype, uint8_t code, uint8_t req_type)
{
    *rtype = ANNFW_MSG_NACK;
    r[0] = code;
    r[1] = req_type;
    return 2u;
}

static uint8_t do_param(annfw_link_t *l, uint8_t type, const uint8_t *p, uint8_t len, uint8_t *r,
                        uint8_t *rtype)
{
    const annfw_link_app_t *a = l->app;
    uint8_t id;
    int32_t value = 0;
    uint8_t res;
    if ((type == ANNFW_MSG_PARAM_GET && len != 1u) || (type == ANNFW_MSG_PARAM_SET && len != 5u)) {
        return nack(r, rtype, ANNFW_ERR_BAD_LENGTH, type);
    }
    id = p[0];
    if (type == ANNFW_MSG_PARAM_SET) {
        value = u32_to_i32(get_u32(&p[1]));
    }
    if (id == ANNFW_PARAM_WATCHDOG_MS) {
        if (type == ANNFW_MSG_PARAM_SET) {
            if (value < 5 || value > 60000) {
                res = ANNFW_ERR_BAD_PARAM;
            } else {
                l->watchdog_ms = (uint32_t)value;
                res = ANNFW_OK;
            }
        } else {
            res = ANNFW_OK;
        }
        value = (int32_t)l->watchdog_ms;
    } else if (type == ANNFW_MSG_PARAM_GET) {
        if (a == NULL || a->param_get == NULL) {
            return nack(r, rtype, ANNFW_ERR_UNKNOWN_TYPE, type);
        }
        res = a->param_get(a->ctx, id, &value);
    } else {
        int32_t applied = value;
        if (a == NULL || a->param_set == NULL) {
            return nack(r, rtype, ANNFW_ERR_UNKNOWN_TYPE, type);
        }
        res = a->param_set(a->ctx, id, value, &applied);
        value = applied;
    }
    *rtype = ANNFW_MSG_PARAM_VALUE;
    r[0] = id;
    r[1] = res;
    put_u32(&r[2], i32_to_u32(value));
    return 6u;
}

static uint8_t do_pil(annfw_link_t *l, const uint8_t *p, uint8_t len, uint8_t *r, uint8_t *rtype)
{
    const annfw_link_app_t *a = l->app;
    int32_t in[ANNFW_LINK_MAX_IO];
    int32_t out[ANNFW_LINK_MAX_IO];
    uint8_t n_in;
    uint8_t n_out = 0;
    uint8_t i;
    uint8_t res;
    uint32_t step;
    if (a == NULL || a->pil_step == NULL) {
        return nack(r, rtype, ANNFW_ERR_UNKNOWN_TYPE, ANNFW_MSG_PIL_STEP);
    }
    if (l->mode != ANNFW_MODE_PIL) {
        return nack(r, rtype, ANNFW_ERR_WRONG_MODE, ANNFW_MSG_PIL_STEP);
    }
    if (len < 4u || ((len - 4u) & 3u) != 0u || (len - 4u) / 4u > ANNFW_LINK_MAX_IO) {
        return nack(r, rtype, ANNFW_ERR_BAD_LENGTH, ANNFW_MSG_PIL_STEP);
    }
    step = get_u32(p);
    n_in = (uint8_t)((len - 4u) / 4u);
    for (i = 0; i < n_in; i++) {
        in[i] = u32_to_i32(get_u32(&p[4u + 4u * i]));
    }
    res = a->pil_step(a->ctx, step, in, n_in, out, &n_out);
    if (res != ANNFW_OK) {
        return nack(r, rtype, res, ANNFW_MSG_PIL_STEP);
    }
    if (n_out > ANNFW_LINK_MAX_IO) {
        n_out = ANNFW_LINK_MAX_IO;
    }
    *rtype = ANNFW_MSG_PIL_RESULT;
    put_u32(r, step);
    for (i = 0; i < n_out; i++) {
        put_u32(&r[4u + 4u * i], i32_to_u32(out[i]));
    }
    return (uint8_t)(4u + 4u * n_out);
}

/* A damaged frame from the host (protocol 2): NACK(BAD_FRAME) at once, with the seq of the last
 * request taken and `req_type` (0 when the type cannot be known, as on the UART), so that the
 * host re-sends now instead of waiting out a timeout.  The response cache is left alone. */
static void nack_bad_frame(annfw_link_t *l, uint8_t port, uint8_t req_type)
{
    uint8_t r[2];
    r[0] = ANNFW_ERR_BAD_FRAME;
    r[1] = req_type;
    (void)send_msg(l, port, ANNFW_MSG_NACK, l->last_rx_seq, r, 2u);
}

/* Requests whose payload is never empty: sent empty they ask for the cached reply (protocol 2). */
static int asks_for_reply(uint8_t type, uint8_t len)
{
    return len == 0u && (type == ANNFW_MSG_MODE_SET || type == ANNFW_MSG_PIL_STEP ||
                         type == ANNFW_MSG_PARAM_GET || type == ANNFW_MSG_PARAM_SET);
}

/* Handle one valid message from the host that arrived on `port`. */
static void dispatch(annfw_link_t *l, uint8_t port, uint8_t type, uint16_t seq, const uint8_t *p,
                     uint8_t len)
{
    const annfw_link_app_t *a = l->app;
    uint8_t *r = l->resp;
    uint8_t rtype = 0;
    uint8_t rlen = 0;
    uint8_t respond = 1;

    l->cnt.rx_frames++;
    l->quiet_ms = 0;
    l->port = port;
    if (type & 0x80u) {
        return; /* a target-to-host message echoed back: ignore */
    }
    if (type != ANNFW_MSG_HELLO && l->resp_valid && type == l->req_type && seq == l->req_seq) {
        /* retry of the last request (whole, or empty: a request for the reply again): answer
         * again from the cache without executing it twice */
        l->cnt.rx_duplicates++;
        (void)send_msg(l, port, l->resp_type, seq, l->resp, l->resp_len);
        return;
    }
    if (type != ANNFW_MSG_HELLO && l->have_rx_seq && (uint16_t)(seq - l->last_rx_seq) >= 0x8000u) {
        /* older than the last request taken: a late or duplicated frame (CAN may deliver one
         * after newer ones); executing it would run a step or a mode change twice */
        l->cnt.rx_stale++;
        return;
    }
    if (asks_for_reply(type, len)) {
        /* the reply asked for is not the cached one: the request itself never arrived */
        uint8_t nr[2];
        nr[0] = ANNFW_ERR_NOT_CACHED;
        nr[1] = type;
        (void)send_msg(l, port, ANNFW_MSG_NACK, seq, nr, 2u);
        return;
    }
    if (type == ANNFW_MSG_HELLO) {
        l->have_rx_seq = 0; /* a new host session numbers from scratch */
    }
    if (l->have_rx_seq) {
        uint16_t d = (uint16_t)(seq - l->last_rx_seq);
        if (d > 1u && d < 0x8000u) {
            l->cnt.rx_lost += (uint32_t)(d - 1u);
        }
    }
    l->have_rx_seq = 1;
    l->last_rx_seq = seq;
    l->resp_valid = 0;

    switch (type) {
    case ANNFW_MSG_HELLO:
        rtype = ANNFW_MSG_IDENTITY;
        rlen = build_identity(l, r, 0u);
        break;
    case ANNFW_MSG_MODE_SET:
        if (len != 1u || p[0] > ANNFW_MODE_STREAM) {
            rlen = nack(r, &rtype, ANNFW_ERR_BAD_LENGTH, type);
            break;
        }
        {
            uint8_t res = ANNFW_OK;
            if (a != NULL && a->set_mode != NULL) {
                res = a->set_mode(a->ctx, p[0]);
            }
            if (res == ANNFW_OK) {
                l->mode = p[0];
                l->faults = (uint16_t)(l->faults & ~ANNFW_FAULT_WATCHDOG);
            }
            rtype = ANNFW_MSG_MODE_ACK;
            r[0] = l->mode;
            r[1] = res;
            rlen = 2u;
        }
        break;
    case ANNFW_MSG_PIL_STEP:
        rlen = do_pil(l, p, len, r, &rtype);
        break;
    case ANNFW_MSG_SETPOINT:
        respond = 0; /* fire and forget; errors are reported as NACK */
        if (l->mode != ANNFW_MODE_STREAM) {
            rlen = nack(r, &rtype, ANNFW_ERR_WRONG_MODE, type);
            respond = 1;
        } else if ((len & 3u) != 0u || len / 4u > ANNFW_LINK_MAX_IO) {
            rlen = nack(r, &rtype, ANNFW_ERR_BAD_LENGTH, type);
            respond = 1;
        } else if (a != NULL && a->setpoint != NULL) {
            int32_t v[ANNFW_LINK_MAX_IO];
            uint8_t i;
            uint8_t n = (uint8_t)(len / 4u);
            for (i = 0; i < n; i++) {
                v[i] = u32_to_i32(get_u32(&p[4u * i]));
            }
            (void)a->setpoint(a->ctx, v, n);
        }
        break;
    case ANNFW_MSG_PARAM_GET:
    case ANNFW_MSG_PARAM_SET:
        rlen = do_param(l, type, p, len, r, &rtype);
        break;
    case ANNFW_MSG_STATUS_GET:
        rtype = ANNFW_MSG_STATUS;
        rlen = build_status(l, r);
        break;
    case ANNFW_MSG_HEARTBEAT:
        rtype = ANNFW_MSG_HEARTBEAT_ACK;
        rlen = (len > 4u) ? 4u : len;
        {
            uint8_t i;
            for (i = 0; i < rlen; i++) {
                r[i] = p[i];
            }
        }
        break;
    default:
        rlen = nack(r, &rtype, ANNFW_ERR_UNKNOWN_TYPE, type);
        break;
    }
    if (!respond) {
        return;
    }
    l->req_type = type;
    l->req_seq = seq;
    l->resp_type = rtype;
    l->resp_len = rlen;
    l->resp_valid = 1;
    (void)send_msg(l, port, rtype, seq, r, rlen);
}

/* ------------------------------------------------------------ receive */

#if ANNFW_LINK_ENABLE_CAN
/* Widen an 8-bit CAN seq to the 16-bit value nearest to the last one seen. */
static uint16_t extend_seq(const annfw_link_t *l, uint8_t s8)
{
    uint8_t d = (uint8_t)(s8 - (uint8_t)(l->last_rx_seq & 0xFFu));
    if (d < 0x80u) {
        return (uint16_t)(l->last_rx_seq + d);
    }
    return (uint16_t)(l->last_rx_seq - (uint16_t)(0x100u - d));
}
#endif

#if ANNFW_LINK_ENABLE_UART
static void finish_block(annfw_link_t *l)
{
    size_t n;
    uint32_t crc;
    if (l->rx_overflow) {
        l->rx_overflow = 0;
        l->rx_len = 0;
        l->cnt.rx_overflows++;
        l->faults = (uint16_t)(l->faults | ANNFW_FAULT_RX_OVERFLOW);
        nack_bad_frame(l, ANNFW_PORT_UART, 0u);
        return;
    }
    if (l->rx_len == 0u) {
        return; /* empty block: sync preamble */
    }
    n = annfw_cobs_decode(l->rx_buf, l->rx_len, l->rx_buf, sizeof l->rx_buf);
    l->rx_len = 0;
    if (n == (size_t)-1 || n < ANNFW_LINK_HEADER_LEN + ANNFW_LINK_CRC_LEN || n > ANNFW_LINK_MAX_RAW) {
        l->cnt.rx_cobs_errors++;
        nack_bad_frame(l, ANNFW_PORT_UART, 0u);
        return;
    }
    crc = annfw_crc32(0, l->rx_buf, n - ANNFW_LINK_CRC_LEN);
    if (crc != get_u32(&l->rx_buf[n - ANNFW_LINK_CRC_LEN])) {
        l->cnt.rx_crc_errors++;
        l->faults = (uint16_t)(l->faults | ANNFW_FAULT_RX_CRC);
        nack_bad_frame(l, ANNFW_PORT_UART, 0u);
        return;
    }
    dispatch(l, ANNFW_PORT_UART, l->rx_buf[0], get_u16(&l->rx_buf[1]), &l->rx_buf[3],
             (uint8_t)(n - ANNFW_LINK_HEADER_LEN - ANNFW_LINK_CRC_LEN));
}
#endif

void annfw_link_rx_bytes(annfw_link_t *l, const uint8_t *data, size_t len)
{
#if ANNFW_LINK_ENABLE_UART
    size_t i;
    for (i = 0; i < len; i++) {
        uint8_t b = data[i];
        if (b == 0u) {
            finish_block(l);
        } else if (!l->rx_overflow) {
            if (l->rx_len >= sizeof l->rx_buf) {
                l->rx_overflow = 1;
            } else {
                l->rx_buf[l->rx_len] = b;
                l->rx_len++;
            }
        }
    }
#else
    (void)l;
    (void)data;
    (void)len;
#endif
}

void annfw_link_rx_can(annfw_link_t *l, uint32_t id, uint8_t is_extended, const uint8_t *data,
                       uint8_t dlc)
{
#if ANNFW_LINK_ENABLE_CAN
    uint8_t type;
    uint8_t s8;
    uint8_t pci;
    uint8_t i;
    if (is_extended || id > 0x7FFu || (id & CAN_DIR_BIT) != 0u) {
        return; /* not ours, or target-to-host traffic */
    }
    if (((id >> 7) & 7u) != l->node) {
        return;
    }
    type = (uint8_t)(id & 0x7Fu);
    if (dlc < 2u || dlc > 8u) {
        l->cnt.rx_cobs_errors++;
        nack_bad_frame(l, ANNFW_PORT_CAN, type);
        return;
    }
    s8 = data[0];
    pci = data[1];
    if (pci == CAN_PCI_SINGLE) {
        l->can_active = 0;
        dispatch(l, ANNFW_PORT_CAN, type, extend_seq(l, s8), &data[2],
                 (uint8_t)(dlc - 2u));
        return;
    }
    if (pci == CAN_PCI_FIRST) {
        if (dlc != 8u || data[2] <= CAN_SINGLE_MAX || data[2] > ANNFW_LINK_MAX_PAYLOAD) {
            l->cnt.rx_cobs_errors++;
            l->can_active = 0;
            nack_bad_frame(l, ANNFW_PORT_CAN, type);
            return;
        }
        l->can_active = 1;
        l->can_type = type;
        l->can_seq = s8;
        l->can_next = 1;
        l->can_need = data[2];
        for (i = 0; i < 5u; i++) {
            l->can_buf[i] = data[3u + i];
        }
        l->can_have = 5;
        return;
    }
    if ((pci & 0xC0u) == CAN_PCI_CONS) {
        uint8_t k = (uint8_t)(pci & 0x3Fu);
        uint16_t total;
        if (!l->can_active && (type != l->can_type || s8 != l->can_seq)) {
            /* a segment of a message whose first segment never came: NACK it once (its other
             * segments then match can_type/can_seq and are dropped quietly) */
            l->can_type = type;
            l->can_seq = s8;
            l->cnt.rx_lost++;
            nack_bad_frame(l, ANNFW_PORT_CAN, type);
            return;
        }
        if (!l->can_active || type != l->can_type || s8 != l->can_seq) {
            return; /* stray, late or duplicated segment */
        }
        if (k < l->can_next) {
            return; /* a repeat of a segment already taken (duplicated or late frame) */
        }
        if (k != l->can_next) {
            l->can_active = 0; /* a segment was lost: drop the message */
            l->cnt.rx_lost++;
            nack_bad_frame(l, ANNFW_PORT_CAN, type);
            return;
        }
        total = (uint16_t)(l->can_need + 4u);
        for (i = 2; i < dlc && l->can_have < total; i++) {
            l->can_buf[l->can_have] = data[i];
            l->can_have++;
        }
        l->can_next++;
        if (l->can_have < total) {
            return;
        }
        l->can_active = 0;
        {
            uint8_t hdr[2];
            uint32_t crc;
            hdr[0] = type;
            hdr[1] = s8;
            crc = annfw_crc32(annfw_crc32(0, hdr, 2), l->can_buf, l->can_need);
            if (crc != get_u32(&l->can_buf[l->can_need])) {
                l->cnt.rx_crc_errors++;
                nack_bad_frame(l, ANNFW_PORT_CAN, type);
                return;
            }
        }
        dispatch(l, ANNFW_PORT_CAN, type, extend_seq(l, s8), l->can_buf,
                 l->can_need);
        return;
    }
    l->cnt.rx_cobs_errors++;
    nack_bad_frame(l, ANNFW_PORT_CAN, type);
#else
    (void)l;
    (void)id;
    (void)is_extended;
    (void)data;
    (void)dlc;
#endif
}

/* ------------------------------------------------------------ init, clock */

void annfw_link_init(annfw_link_t *l, const annfw_link_hal_t *hal, const annfw_link_app_t *app,
                     uint8_t node, uint8_t port)
{
    uint8_t *b = (uint8_t *)l;
    size_t i;
    for (i = 0; i < sizeof *l; i++) {
        b[i] = 0;
    }
    l->hal = hal;
    l->app = app;
    l->node = (uint8_t)(node & 7u);
    l->port = port;
    l->mode = ANNFW_MODE_IDLE;
    l->watchdog_ms = ANNFW_LINK_WATCHDOG_MS;
}

void annfw_link_tick(annfw_link_t *l, uint32_t elapsed_ms)
{
    l->uptime_ms += elapsed_ms;
    if (l->mode == ANNFW_MODE_IDLE) {
        l->quiet_ms = 0;
        return;
    }
    l->quiet_ms += elapsed_ms;
    if (l->quiet_ms >= l->watchdog_ms) {
        uint8_t r[17];
        uint8_t n;
        l->quiet_ms = 0;
        l->mode = ANNFW_MODE_IDLE;
        l->faults = (uint16_t)(l->faults | ANNFW_FAULT_WATCHDOG);
        if (l->app != NULL) {
            if (l->app->watchdog_expired != NULL) {
                l->app->watchdog_expired(l->app->ctx);
            }
            if (l->app->set_mode != NULL) {
                (void)l->app->set_mode(l->app->ctx, ANNFW_MODE_IDLE);
            }
        }
        n = build_status(l, r);
        (void)annfw_link_send(l, ANNFW_MSG_STATUS_EVENT, r, n);
    }
}
