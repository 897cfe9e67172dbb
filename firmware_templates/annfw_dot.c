/* annfw_dot.c - portable C of the kernels in annfw_dot.h (host, or any core with ANNFW_PORTABLE);
 * on Thumb-2 cores annfw_dot_m4.S defines them instead, on ARMv6-M annfw_dot_v6m.S.  The same integers: every sum is exact
 * (int32 rows: the plan proves no partial sum leaves int32; int64 rows: each pair of products fits
 * int32, |lo*lo + hi*hi| < 2^31, and is added to the int64 accumulator).  Written for ARMv6-M's
 * 32-bit MULS and eight low registers: two rows share each load of an activation pair. */
#include "annfw_dot.h"
#include "annfw_fixed.h"

#if !ANNFW_DOT_V7M && !ANNFW_DOT_V6M

/* lo: one SXTH (ARMv6-M has it; gcc does not see it in the portable xor form of annfw_lo16); the
 * conversion to int16_t is modular on every compiler annfw supports, checked here */
typedef char annfw_dot_requires_modular_int16[(int16_t)(uint16_t)0x8001u == -32767 ? 1 : -1];
static inline int32_t dot_lo(int32_t v) { return (int16_t)v; }
static inline int32_t dot_hi(int32_t v) { return v >> 16; }

/* the four accumulators of an int32 group (the MAC loop; a function of its own so that `annfw bench`
 * counts it apart); returns the group's shifts.  Four rows share each activation pair: on ARMv6-M
 * the accumulators live in high registers (ADD), the products in the low ones (MULS). */
#if defined(__GNUC__)
__attribute__((noinline))
#endif
static const int32_t *annfw_dot_mac_32(const int32_t *w, const int32_t *x, int nw, int32_t acc[4])
{
    const int32_t *const end = x + nw;
    const int32_t *p = w + 4;
    const int32_t *q = x;
    int32_t a0 = w[0], a1 = w[1], a2 = w[2], a3 = w[3];
    do {
        const int32_t v = *q++;
        const int32_t xl = dot_lo(v), xh = dot_hi(v);
        a0 += dot_lo(p[0]) * xl + dot_hi(p[0]) * xh;
        a1 += dot_lo(p[1]) * xl + dot_hi(p[1]) * xh;
        a2 += dot_lo(p[2]) * xl + dot_hi(p[2]) * xh;
        a3 += dot_lo(p[3]) * xl + dot_hi(p[3]) * xh;
        p += 4;
    } while (q != end);
    acc[0] = a0;
    acc[1] = a1;
    acc[2] = a2;
    acc[3] = a3;
    return p;
}

/* the two accumulators of an int64 group (the MAC loop); returns the group's shifts.  Each pair of
 * products is an exact int32 s (|lo*lo + hi*hi| < 2^31); its high half s >> 16 and its low half
 * s & 0xFFFF go to two int32 sums that cannot overflow (at most nw terms of 2^15 and of 2^16), put
 * together once per row: four instructions per pair on ARMv6-M (ASRS, UXTH, two ADD), no carries. */
#if defined(__GNUC__)
__attribute__((noinline))
#endif
static const int32_t *annfw_dot_mac_64(const int32_t *w, const int32_t *x, int nw, int64_t acc[2])
{
    const int32_t *const end = x + nw;
    const int32_t *p = w + 4;
    const int32_t *q = x;
    int32_t h0 = 0, h1 = 0, l0 = 0, l1 = 0;
    do {
        const int32_t v0 = q[0], v1 = q[1];
        const int32_t xl0 = dot_lo(v0), xh0 = dot_hi(v0), xl1 = dot_lo(v1), xh1 = dot_hi(v1);
        int32_t s;
        s = dot_lo(p[0]) * xl0 + dot_hi(p[0]) * xh0;
        h0 += s >> 16;
        l0 += s & 0xFFFF;
        s = dot_lo(p[1]) * xl1 + dot_hi(p[1]) * xh1;
        h0 += s >> 16;
        l0 += s & 0xFFFF;
        s = dot_lo(p[2]) * xl0 + dot_hi(p[2]) * xh0;
        h1 += s >> 16;
        l1 += s & 0xFFFF;
        s = dot_lo(p[3]) * xl1 + dot_hi(p[3]) * xh1;
        h1 += s >> 16;
        l1 += s & 0xFFFF;
        p += 4;
        q += 2;
    } while (q != end);
    acc[0] = (int64_t)w[1] * 4294967296 + (int64_t)(uint32_t)w[0] + (int64_t)h0 * 65536 + l0;
    acc[1] = (int64_t)w[3] * 4294967296 + (int64_t)(uint32_t)w[2] + (int64_t)h1 * 65536 + l1;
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
        w = annfw_dot_mac_32(w, x, nw, a);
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
        w = annfw_dot_mac_64(w, x, nw, a);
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
        w = annfw_dot_mac_32(w, x, nw, a);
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
        w = annfw_dot_mac_64(w, x, nw, a);
        /* the plan proves |acc >> s| <= 2^29: the int32 conversion is exact */
        *out = annfw_pack16(annfw_tanh_q16_q15((int32_t)(a[0] >> w[0])), annfw_tanh_q16_q15((int32_t)(a[1] >> w[2])));
        w += 4;
    }
}

#else
typedef int annfw_dot_c_unused; /* ISO C: a translation unit is not empty */
#endif
