/*
 * Fuzz driver for the annfw link layer's frame parsers (UART deframer, CAN
 * reassembly, dispatch).  Built by fuzz/run_fuzz.py either as a libFuzzer
 * target (clang -fsanitize=fuzzer) or, with -DFUZZ_STANDALONE, as a long
 * randomised run.  Aborts if the link ever emits a malformed frame.
 *
 * Input layout: byte 0 selects the mode (even = UART bytes, odd = CAN frames
 * as [id_lo id_hi dlc d0..d7] records); the rest is the stream.
 */
#include "annfw_link.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    uint32_t acc;
    int32_t params[4];
    annfw_link_identity_t id;
    uint8_t sha[32];
    annfw_link_iofmt_t fmts[24];
} fz_app_t;

static void check_frame(const uint8_t *data, uint16_t len)
{
    uint8_t raw[ANNFW_LINK_MAX_BLOCK];
    size_t n;
    uint32_t crc;
    if (len >= 3u && data[len - 1u] == 0u && data[len - 2u] == 0u) {
        len--; /* the second delimiter every UART frame carries (an empty block) */
    }
    if (len < 2u || data[len - 1u] != 0u || memchr(data, 0, (size_t)len - 1u) != NULL) {
        abort();
    }
    n = annfw_cobs_decode(data, (size_t)len - 1u, raw, sizeof raw);
    if (n == (size_t)-1 || n < 7u) {
        abort();
    }
    crc = (uint32_t)raw[n - 4] | ((uint32_t)raw[n - 3] << 8) | ((uint32_t)raw[n - 2] << 16) |
          ((uint32_t)raw[n - 1] << 24);
    if (crc != annfw_crc32(0, raw, n - 4u)) {
        abort();
    }
}

static void hal_write(void *ctx, const uint8_t *data, uint16_t len)
{
    (void)ctx;
    check_frame(data, len);
}

static int hal_can(void *ctx, uint16_t id, const uint8_t *data, uint8_t dlc)
{
    (void)ctx;
    (void)data;
    if (dlc < 2u || dlc > 8u || id > 0x7FFu || !(id & 0x400u)) {
        abort();
    }
    return 0;
}

static const annfw_link_identity_t *fz_identity(void *ctx)
{
    return &((fz_app_t *)ctx)->id;
}

static uint8_t fz_mode(void *ctx, uint8_t m)
{
    (void)ctx;
    return m == 2u ? ANNFW_ERR_REJECTED : ANNFW_OK;
}

static uint8_t fz_pil(void *ctx, uint32_t step, const int32_t *in, uint8_t n_in, int32_t *out,
                      uint8_t *n_out)
{
    fz_app_t *a = (fz_app_t *)ctx;
    uint8_t i;
    for (i = 0; i < n_in; i++) {
        a->acc += (uint32_t)in[i];
        out[i] = in[i];
    }
    (void)step;
    *n_out = (uint8_t)(n_in == 0u ? 12u : n_in); /* exercise the full output path */
    for (i = n_in; i < *n_out; i++) {
        out[i] = 0;
    }
    return ANNFW_OK;
}

static uint8_t fz_get(void *ctx, uint8_t id, int32_t *v)
{
    fz_app_t *a = (fz_app_t *)ctx;
    if (id >= 4u) {
        return ANNFW_ERR_BAD_PARAM;
    }
    *v = a->params[id];
    return ANNFW_OK;
}

static uint8_t fz_set(void *ctx, uint8_t id, int32_t v, int32_t *applied)
{
    fz_app_t *a = (fz_app_t *)ctx;
    if (id >= 4u) {
        return ANNFW_ERR_BAD_PARAM;
    }
    a->params[id] = v;
    *applied = v;
    return ANNFW_OK;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fz_app_t app;
    annfw_link_t link;
    annfw_link_hal_t hal = {hal_write, hal_can, NULL};
    annfw_link_app_t cb = {fz_identity, fz_mode, fz_pil, NULL, fz_get, fz_set, NULL, NULL, NULL};
    memset(&app, 0, sizeof app);
    app.id.fw_version = "fuzz-target-v1.0-long-name"; /* longer than 16: truncated */
    app.id.model_sha256 = app.sha;
    app.id.board_sha256 = app.sha;
    app.id.n_inputs = 12;
    app.id.n_outputs = 12;
    app.id.formats = app.fmts;
    cb.ctx = &app;
    if (size == 0u) {
        return 0;
    }
    annfw_link_init(&link, &hal, &cb, 0, (data[0] & 1u) ? ANNFW_PORT_CAN : ANNFW_PORT_UART);
    annfw_link_announce(&link);
    if ((data[0] & 1u) == 0u) {
        /* UART: feed in chunks whose sizes come from the data itself */
        size_t pos = 1;
        while (pos < size) {
            size_t n = (size_t)(data[pos] % 37u) + 1u;
            if (n > size - pos) {
                n = size - pos;
            }
            annfw_link_rx_bytes(&link, data + pos, n);
            annfw_link_tick(&link, data[pos] & 7u);
            pos += n;
        }
    } else {
        size_t pos = 1;
        while (pos + 3u <= size) {
            uint32_t id = (uint32_t)data[pos] | ((uint32_t)(data[pos + 1u] & 0x07u) << 8);
            uint8_t dlc = (uint8_t)(data[pos + 2u] & 0x0Fu);
            uint8_t frame[8] = {0};
            size_t avail = size - pos - 3u;
            size_t take = dlc > 8u ? 8u : dlc;
            if (take > avail) {
                take = avail;
            }
            memcpy(frame, data + pos + 3u, take);
            annfw_link_rx_can(&link, id, (uint8_t)(data[pos + 1u] >> 7), frame, dlc > 8u ? 8u : dlc);
            annfw_link_tick(&link, 1);
            pos += 3u + take;
        }
    }
    return 0;
}

#ifdef FUZZ_STANDALONE
#include <stdio.h>

/* Randomised run without libFuzzer: random inputs, plus mutated valid frames. */
int main(int argc, char **argv)
{
    unsigned long runs = argc > 1 ? strtoul(argv[1], NULL, 10) : 100000ul;
    unsigned long seed = argc > 2 ? strtoul(argv[2], NULL, 10) : 1ul;
    uint8_t buf[2048];
    unsigned long r;
    uint32_t x = (uint32_t)seed * 2654435761u + 1u;
    for (r = 0; r < runs; r++) {
        size_t n;
        size_t i;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        n = (size_t)(x % sizeof buf);
        buf[0] = (uint8_t)x;
        i = 1;
        while (i < n) {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            if ((buf[0] & 1u) == 0u && (x & 3u) == 0u && n - i > 140u) {
                /* a valid frame with random content, maybe mutated */
                uint8_t p[ANNFW_LINK_MAX_PAYLOAD];
                uint8_t len = (uint8_t)((x >> 8) % (ANNFW_LINK_MAX_PAYLOAD + 1u));
                size_t k;
                size_t m;
                for (k = 0; k < len; k++) {
                    p[k] = (uint8_t)(x >> (k & 15u)) ^ (uint8_t)k;
                }
                m = annfw_link_encode_frame((uint8_t)((x >> 4) % 10u), (uint16_t)(x >> 16), p, len,
                                            buf + i, n - i);
                if (m > 0u && (x & 0x10u)) {
                    buf[i + (x >> 5) % m] ^= (uint8_t)(1u << ((x >> 9) & 7u));
                }
                i += m > 0u ? m : 1u;
            } else {
                buf[i++] = (uint8_t)(x >> 24);
            }
        }
        LLVMFuzzerTestOneInput(buf, n);
    }
    printf("executions: %lu\ncrashes: 0\n", runs);
    return 0;
}
#endif
