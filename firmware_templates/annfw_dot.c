/* annfw_dot.c - portable C of the kernels in annfw_dot.h (host, Cortex-M0/M0+/M3).
 * On a core with the DSP extension annfw_dot_m4.S defines them instead. */
#include "annfw_dot.h"

#if !(defined(__ARM_FEATURE_DSP) && defined(__thumb2__) && !defined(ANNFW_PORTABLE))

static inline int32_t dot_lo(int32_t v) { return (int32_t)(int16_t)(((v & 0xFFFF) ^ 0x8000) - 0x8000); }
static inline int32_t dot_hi(int32_t v) { return v >> 16; }

void annfw_dot4_32(const int32_t *w, const int32_t *x, int nw, const int32_t b[4], int32_t acc[4])
{
    /* two rows per pass, each activation pair loaded once per pass (ARMv6-M: few registers,
     * MULS and ADDS; a 32-bit product of two int16 never overflows) */
    int r;
    for (r = 0; r < 4; r += 2) {
        const int32_t *p = w + r;
        const int32_t *q = x;
        const int32_t *end = x + nw;
        int32_t a0 = b[r], a1 = b[r + 1];
        while (q != end) {
            const int32_t v = *q++;
            const int32_t xl = dot_lo(v), xh = dot_hi(v);
            const int32_t w0 = p[0], w1 = p[1];
            a0 += dot_lo(w0) * xl;
            a1 += dot_lo(w1) * xl;
            a0 += dot_hi(w0) * xh;
            a1 += dot_hi(w1) * xh;
            p += 4;
        }
        acc[r] = a0;
        acc[r + 1] = a1;
    }
}

void annfw_dot4_64(const int32_t *w, const int32_t *x, int nw, const int64_t b[4], const uint8_t sh[4],
                   int32_t z[4])
{
    int k, r;
    int64_t acc[4];
    for (r = 0; r < 4; r++)
        acc[r] = b[r];
    for (k = 0; k < nw; k++) {
        const int32_t xl = dot_lo(x[k]), xh = dot_hi(x[k]);
        for (r = 0; r < 4; r++) {
            const int32_t v = w[4 * k + r];
            acc[r] += (int64_t)(dot_lo(v) * xl) + (int64_t)(dot_hi(v) * xh);
        }
    }
    for (r = 0; r < 4; r++) {
        const int64_t v = acc[r] >> sh[r];
        z[r] = v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : (int32_t)v);
    }
}

#else
typedef int annfw_dot_c_unused; /* ISO C: a translation unit is not empty */
#endif
