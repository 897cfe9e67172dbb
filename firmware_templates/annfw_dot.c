/* annfw_dot.c - portable C of the kernels in annfw_dot.h (host, Cortex-M0/M0+/M3); on a core with
 * the DSP extension annfw_dot_m4.S defines them instead.  The same integers: every sum is exact
 * (int32 rows: the plan proves no partial sum leaves int32; int64 rows: each pair of products fits
 * int32, |lo*lo + hi*hi| < 2^31, and is added to the int64 accumulator).  Written for ARMv6-M's
 * 32-bit MULS and eight low registers: two rows share each load of an activation pair. */
#include "annfw_dot.h"
#include "annfw_fixed.h"

#if !(defined(__ARM_FEATURE_DSP) && defined(__thumb2__) && !defined(ANNFW_PORTABLE))

static inline int32_t dot_lo(int32_t v) { return ((v & 0xFFFF) ^ 0x8000) - 0x8000; }
static inline int32_t dot_hi(int32_t v) { return v >> 16; }

/* the four accumulators of an int32 group; returns the group's shifts */
static const int32_t *dot32_group(const int32_t *w, const int32_t *x, int nw, int32_t acc[4])
{
    const int32_t *const end = x + nw;
    int r;
    for (r = 0; r < 4; r += 2) {
        const int32_t *p = w + 4 + r;
        const int32_t *q = x;
        int32_t a0 = w[r], a1 = w[r + 1];
        do {
            const int32_t v = *q++;
            const int32_t xl = dot_lo(v), xh = dot_hi(v);
            const int32_t w0 = p[0], w1 = p[1];
            a0 += dot_lo(w0) * xl + dot_hi(w0) * xh;
            a1 += dot_lo(w1) * xl + dot_hi(w1) * xh;
            p += 4;
        } while (q != end);
        acc[r] = a0;
        acc[r + 1] = a1;
    }
    return w + 4 + 4 * nw;
}

static int64_t dot_w64(const int32_t *p) { return (int64_t)p[1] * 4294967296 + (int64_t)(uint32_t)p[0]; }

/* the two accumulators of an int64 group, shifted: (hi:lo) >> s as the low word and the high word */
static const int32_t *dot64_group(const int32_t *w, const int32_t *x, int nw, int64_t acc[2])
{
    const int32_t *const end = x + nw;
    const int32_t *p = w + 4;
    const int32_t *q = x;
    int64_t a0 = dot_w64(w), a1 = dot_w64(w + 2);
    do {
        const int32_t v0 = q[0], v1 = q[1];
        const int32_t xl0 = dot_lo(v0), xh0 = dot_hi(v0), xl1 = dot_lo(v1), xh1 = dot_hi(v1);
        a0 += dot_lo(p[0]) * xl0 + dot_hi(p[0]) * xh0;
        a0 += dot_lo(p[1]) * xl1 + dot_hi(p[1]) * xh1;
        a1 += dot_lo(p[2]) * xl0 + dot_hi(p[2]) * xh0;
        a1 += dot_lo(p[3]) * xl1 + dot_hi(p[3]) * xh1;
        p += 4;
        q += 2;
    } while (q != end);
    acc[0] = a0;
    acc[1] = a1;
    return p;
}

static int32_t dot_sat32(int64_t v)
{
    return v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : (int32_t)v);
}

void annfw_dot32_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z)
{
    int g;
    for (g = 0; g < ng; g++, z += 4) {
        int32_t a[4];
        w = dot32_group(w, x, nw, a);
        z[0] = a[0] >> w[0];
        z[1] = a[1] >> w[1];
        z[2] = a[2] >> w[2];
        z[3] = a[3] >> w[3];
        w += 4;
    }
}

void annfw_dot64_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z)
{
    int g;
    for (g = 0; g < ng; g++, z += 2) {
        int64_t a[2];
        w = dot64_group(w, x, nw, a);
        z[0] = dot_sat32(a[0] >> w[0]);
        z[1] = dot_sat32(a[1] >> w[2]);
        w += 4;
    }
}

void annfw_dot32_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out)
{
    int g;
    for (g = 0; g < ng; g++, out += 2) {
        int32_t a[4];
        w = dot32_group(w, x, nw, a);
        out[0] = annfw_pack16(annfw_tanh_q16_q15(a[0] >> w[0]), annfw_tanh_q16_q15(a[1] >> w[1]));
        out[1] = annfw_pack16(annfw_tanh_q16_q15(a[2] >> w[2]), annfw_tanh_q16_q15(a[3] >> w[3]));
        w += 4;
    }
}

void annfw_dot64_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out)
{
    int g;
    for (g = 0; g < ng; g++, out++) {
        int64_t a[2];
        w = dot64_group(w, x, nw, a);
        /* the plan proves |acc >> s| <= 2^29: the int32 conversion is exact */
        *out = annfw_pack16(annfw_tanh_q16_q15((int32_t)(a[0] >> w[0])), annfw_tanh_q16_q15((int32_t)(a[1] >> w[2])));
        w += 4;
    }
}

#else
typedef int annfw_dot_c_unused; /* ISO C: a translation unit is not empty */
#endif
