/* dot_tanh_exhaustive.c - the tanh inside annfw_dot32_tanh (annfw_dot_m4.S with and without DSP,
 * annfw_dot_v6m.S, annfw_dot.c) against annfw_tanh_q16_q15 of annfw_fixed.h for every pre-activation
 * z in [-(2^19 + 256), 2^19 + 256] and at a few far values up to the plan's limit 2^29.
 *
 * Each group of the stream has its four biases set to four values of z, zero weights and shifts
 * of 0, so acc >> s = z.  Writes two little-endian uint32 to stdout: mismatches, values compared.
 * -DANNFW_TEST_FLIP=Z flips one LSB of the reference at Z (the test that the check can fail). */
#include <stdio.h>
#include <stdint.h>
#include "annfw_dot.h"
#include "annfw_fixed.h"

#define G 64                                /* groups per call: 4 G values of z */
#define GW ANNFW_DOT_W32(2)                 /* words per group, nw = 2 input words */

static int32_t w[G * GW];
static const int32_t x[2] = {0, 0};
static int32_t out[2 * G];
static uint32_t bad, count;

static int16_t ref(int32_t z)
{
    int16_t y = annfw_tanh_q16_q15(z);
#ifdef ANNFW_TEST_FLIP
    if (z == ANNFW_TEST_FLIP) {
        y = (int16_t)(y ^ 1);
    }
#endif
    return y;
}

static void run(const int32_t *z, int n)
{
    int g, r;
    for (g = 0; g < G; g++) {
        for (r = 0; r < 4; r++) {
            w[g * GW + r] = z[(4 * g + r) % n];
        }
    }
    annfw_dot32_tanh(w, x, 2, G, out);
    for (g = 0; g < G; g++) {
        for (r = 0; r < 4; r++) {
            const int32_t word = out[2 * g + r / 2];
            const int16_t y = (r % 2) ? annfw_hi16(word) : annfw_lo16(word);
            if (4 * g + r < n) {
                bad += (y != ref(z[4 * g + r])) ? 1u : 0u;
                count++;
            }
        }
    }
}

static void put32(unsigned char *p, uint32_t v)
{
    p[0] = (unsigned char)(v & 0xFFu);
    p[1] = (unsigned char)((v >> 8) & 0xFFu);
    p[2] = (unsigned char)((v >> 16) & 0xFFu);
    p[3] = (unsigned char)(v >> 24);
}

int main(void)
{
    static const int32_t far[] = {536870912, -536870912, 536870911, -536870911, 1048576, -1048576,
                                  524288, -524288, 524287, -524287, 0, 1, -1, 16384, -16384};
    int32_t z[4 * G];
    int32_t z0, i;
    unsigned char buf[8];
    for (z0 = -(1 << 19) - 256; z0 <= (1 << 19) + 256; z0 += 4 * G) {
        for (i = 0; i < 4 * G; i++) {
            z[i] = z0 + i;
        }
        run(z, 4 * G);
    }
    run(far, (int)(sizeof far / sizeof far[0]));
    put32(buf, bad);
    put32(buf + 4, count);
    fwrite(buf, 1, sizeof buf, stdout);
    fflush(stdout);
    return 0;
}
