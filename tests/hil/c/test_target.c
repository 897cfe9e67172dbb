/*
 * Host test target for the annfw link layer: a small test application behind
 * annfw_link, plus codec helpers the Python tests drive over stdin/stdout.
 *
 *   test_target crc            lines of hex in -> "crc32hex cobshex" lines out
 *   test_target encode         lines "type seq hexpayload" in -> frame hex lines out
 *   test_target serve [can]    a simulated target: link bytes on stdin/stdout
 *                              (or CAN frames as "ID DLC HEX" lines with "can")
 *
 * In serve mode the link clock runs in real time; in stream mode the target
 * sends TELEMETRY at 400 Hz.  The test application:
 *   PIL step: acc += in[0]; out = {acc, 2*in[1], in[2]-step, n_in}  (mod 2^32)
 *   params 0..7 (param 0 clamped to +-1000), others BAD_PARAM;
 *   PARAM_SET 7 = 0x5EB007 resets the target (test hook for reset detection)
 */
#define _POSIX_C_SOURCE 200809L
#include "annfw_link.h"

#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

typedef struct {
    uint32_t acc;
    int32_t params[8];
    int32_t setpoint[ANNFW_LINK_MAX_IO];
    uint8_t n_setpoint;
    uint8_t mode;
    uint32_t coasts;
    uint16_t faults;
    uint8_t reset_requested;
    annfw_link_identity_t id;
    uint8_t model[32];
    uint8_t board[32];
    annfw_link_iofmt_t fmts[7];
} test_app_t;

static int32_t to_i32(uint32_t u)
{
    int32_t v;
    memcpy(&v, &u, sizeof v);
    return v;
}

static const annfw_link_identity_t *app_identity(void *ctx)
{
    test_app_t *a = (test_app_t *)ctx;
    return &a->id;
}

static uint8_t app_set_mode(void *ctx, uint8_t mode)
{
    test_app_t *a = (test_app_t *)ctx;
    a->mode = mode;
    return ANNFW_OK;
}

static uint8_t app_pil_step(void *ctx, uint32_t step, const int32_t *in, uint8_t n_in, int32_t *out,
                            uint8_t *n_out)
{
    test_app_t *a = (test_app_t *)ctx;
    uint32_t i0 = n_in > 0u ? (uint32_t)in[0] : 0u;
    uint32_t i1 = n_in > 1u ? (uint32_t)in[1] : 0u;
    uint32_t i2 = n_in > 2u ? (uint32_t)in[2] : 0u;
    a->acc += i0;
    out[0] = to_i32(a->acc);
    out[1] = to_i32(2u * i1);
    out[2] = to_i32(i2 - step);
    out[3] = (int32_t)n_in;
    *n_out = 4;
    return ANNFW_OK;
}

static uint8_t app_setpoint(void *ctx, const int32_t *v, uint8_t n)
{
    test_app_t *a = (test_app_t *)ctx;
    uint8_t i;
    for (i = 0; i < n; i++) {
        a->setpoint[i] = v[i];
    }
    a->n_setpoint = n;
    return ANNFW_OK;
}

static uint8_t app_param_get(void *ctx, uint8_t id, int32_t *value)
{
    test_app_t *a = (test_app_t *)ctx;
    if (id >= 8u) {
        return ANNFW_ERR_BAD_PARAM;
    }
    *value = a->params[id];
    return ANNFW_OK;
}

static uint8_t app_param_set(void *ctx, uint8_t id, int32_t value, int32_t *applied)
{
    test_app_t *a = (test_app_t *)ctx;
    if (id >= 8u) {
        *applied = 0;
        return ANNFW_ERR_BAD_PARAM;
    }
    if (id == 0u) {
        value = value > 1000 ? 1000 : (value < -1000 ? -1000 : value);
    }
    if (id == 7u && value == 0x5EB007) {
        a->reset_requested = 1; /* test hook: simulate a target reset */
    }
    a->params[id] = value;
    *applied = value;
    return ANNFW_OK;
}

static uint16_t app_faults(void *ctx)
{
    test_app_t *a = (test_app_t *)ctx;
    return a->faults;
}

static void app_watchdog(void *ctx)
{
    test_app_t *a = (test_app_t *)ctx;
    a->coasts++;
    a->faults = (uint16_t)(a->faults | 1u); /* app bit 16: coasting */
}

static void app_init(test_app_t *a)
{
    uint8_t i;
    memset(a, 0, sizeof *a);
    for (i = 0; i < 32u; i++) {
        a->model[i] = i;
        a->board[i] = (uint8_t)(0xA0u + i);
    }
    a->fmts[0] = ANNFW_IOFMT(1, 2, 0);
    a->fmts[1] = ANNFW_IOFMT(1, 1, 12);
    a->fmts[2] = ANNFW_IOFMT(1, 2, 16);
    a->fmts[3] = ANNFW_IOFMT(1, 2, 0);
    a->fmts[4] = ANNFW_IOFMT(1, 2, 0);
    a->fmts[5] = ANNFW_IOFMT(1, 2, 0);
    a->fmts[6] = ANNFW_IOFMT(0, 0, 0);
    a->id.fw_version = "test-1.0";
    a->id.model_sha256 = a->model;
    a->id.board_sha256 = a->board;
    a->id.n_inputs = 3;
    a->id.n_outputs = 4;
    a->id.formats = a->fmts;
}

/* ---------------------------------------------------------------- host HAL */

static int write_all(int fd, const uint8_t *p, size_t n)
{
    while (n > 0u) {
        ssize_t w = write(fd, p, n);
        if (w < 0) {
            if (errno == EINTR) {
                continue;
            }
            return -1;
        }
        p += (size_t)w;
        n -= (size_t)w;
    }
    return 0;
}

static void hal_uart_write(void *ctx, const uint8_t *data, uint16_t len)
{
    (void)ctx;
    (void)write_all(1, data, len);
}

static int hal_can_send(void *ctx, uint16_t id, const uint8_t *data, uint8_t dlc)
{
    char line[40];
    int n;
    uint8_t i;
    (void)ctx;
    n = snprintf(line, sizeof line, "%03X %u ", (unsigned)id, (unsigned)dlc);
    for (i = 0; i < dlc; i++) {
        n += snprintf(line + n, sizeof line - (size_t)n, "%02X", (unsigned)data[i]);
    }
    line[n] = '\n';
    return write_all(1, (const uint8_t *)line, (size_t)n + 1u);
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

static size_t parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    while (s[0] && s[1] && n < cap) {
        int h = hexval(s[0]);
        int lo = hexval(s[1]);
        if (h < 0 || lo < 0) {
            break;
        }
        out[n++] = (uint8_t)(h * 16 + lo);
        s += 2;
    }
    return n;
}

static uint64_t now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static int mode_crc(void)
{
    char line[4096];
    uint8_t buf[2048];
    uint8_t enc[2100];
    while (fgets(line, sizeof line, stdin)) {
        size_t n = parse_hex(line, buf, sizeof buf);
        size_t m = annfw_cobs_encode(buf, n, enc, sizeof enc);
        size_t i;
        printf("%08lX ", (unsigned long)annfw_crc32(0, buf, n));
        for (i = 0; i < m; i++) {
            printf("%02X", enc[i]);
        }
        printf("\n");
    }
    return 0;
}

static int mode_encode(void)
{
    char line[1024];
    while (fgets(line, sizeof line, stdin)) {
        unsigned t = 0;
        unsigned s = 0;
        char hex[600] = {0};
        uint8_t p[256];
        uint8_t out[300];
        size_t n;
        size_t m;
        size_t i;
        if (sscanf(line, "%x %x %599s", &t, &s, hex) < 2) {
            continue;
        }
        if (strcmp(hex, "-") == 0) {
            hex[0] = 0;
        }
        n = parse_hex(hex, p, sizeof p);
        m = annfw_link_encode_frame((uint8_t)t, (uint16_t)s, p, (uint8_t)n, out, sizeof out);
        for (i = 0; i < m; i++) {
            printf("%02X", out[i]);
        }
        printf("\n");
    }
    return 0;
}

static int mode_serve(int can)
{
    test_app_t app;
    annfw_link_t link;
    annfw_link_hal_t hal = {hal_uart_write, hal_can_send, NULL};
    annfw_link_app_t cb = {app_identity, app_set_mode, app_pil_step, app_setpoint, app_param_get,
                           app_param_set, app_faults, app_watchdog, NULL};
    uint8_t buf[512];
    char line[128];
    size_t line_len = 0;
    uint64_t last_ms_us;
    uint64_t next_tlm_us;
    uint32_t tick = 0;
    app_init(&app);
    cb.ctx = &app;
    annfw_link_init(&link, &hal, &cb, 0, can ? ANNFW_PORT_CAN : ANNFW_PORT_UART);
    annfw_link_announce(&link);
    last_ms_us = now_us();
    next_tlm_us = last_ms_us + 2500u;
    for (;;) {
        struct pollfd pfd;
        uint64_t t;
        int rc;
        pfd.fd = 0;
        pfd.events = POLLIN;
        pfd.revents = 0;
        rc = poll(&pfd, 1, 1);
        if (rc > 0 && (pfd.revents & (POLLIN | POLLHUP | POLLERR))) {
            ssize_t n = read(0, buf, sizeof buf);
            if (n <= 0) {
                if (n < 0 && errno == EINTR) {
                    continue;
                }
                return 0; /* host closed the link */
            }
            if (!can) {
                annfw_link_rx_bytes(&link, buf, (size_t)n);
                if (app.reset_requested) {
                    app_init(&app);
                    annfw_link_init(&link, &hal, &cb, 0, ANNFW_PORT_UART);
                    annfw_link_announce(&link);
                }
            } else {
                ssize_t i;
                for (i = 0; i < n; i++) {
                    char c = (char)buf[i];
                    if (c == '\n' || line_len + 1u >= sizeof line) {
                        unsigned id = 0;
                        unsigned dlc = 0;
                        char hex[40] = {0};
                        uint8_t d[8];
                        line[line_len] = 0;
                        line_len = 0;
                        if (sscanf(line, "%x %u %39s", &id, &dlc, hex) >= 2 && dlc <= 8u) {
                            size_t got = parse_hex(hex, d, sizeof d);
                            if (got == dlc) {
                                annfw_link_rx_can(&link, id, 0, d, (uint8_t)dlc);
                                if (app.reset_requested) {
                                    app_init(&app);
                                    annfw_link_init(&link, &hal, &cb, 0, ANNFW_PORT_CAN);
                                    annfw_link_announce(&link);
                                }
                            }
                        }
                    } else {
                        line[line_len++] = c;
                    }
                }
            }
        }
        t = now_us();
        if (t - last_ms_us >= 1000u) {
            uint32_t ms = (uint32_t)((t - last_ms_us) / 1000u);
            last_ms_us += (uint64_t)ms * 1000u;
            annfw_link_tick(&link, ms);
        }
        if (t >= next_tlm_us) {
            next_tlm_us += 2500u;
            if (t > next_tlm_us + 50000u) {
                next_tlm_us = t + 2500u; /* fell behind (e.g. stopped): resync */
            }
            tick++;
            if (annfw_link_mode(&link) == ANNFW_MODE_STREAM) {
                int32_t v[3];
                v[0] = app.n_setpoint ? app.setpoint[0] : 0;
                v[1] = (int32_t)(tick & 0xFFFFu);
                v[2] = (int32_t)link.cnt.rx_frames;
                (void)annfw_link_send_telemetry(&link, tick, v, 3);
            }
        }
    }
}

int main(int argc, char **argv)
{
    if (argc >= 2 && strcmp(argv[1], "crc") == 0) {
        return mode_crc();
    }
    if (argc >= 2 && strcmp(argv[1], "encode") == 0) {
        return mode_encode();
    }
    if (argc >= 2 && strcmp(argv[1], "serve") == 0) {
        return mode_serve(argc >= 3 && strcmp(argv[2], "can") == 0);
    }
    fprintf(stderr, "usage: %s crc|encode|serve [can]\n", argv[0]);
    return 2;
}
