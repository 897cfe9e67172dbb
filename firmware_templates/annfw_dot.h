/* annfw_dot.h - looped dot-product kernels of annfw's wide layers, shared by every model.
 *
 * void annfw_dot4_32(const int32_t *w, const int32_t *x, int nw, const int32_t b[4], int32_t acc[4]);
 * void annfw_dot4_64(const int32_t *w, const int32_t *x, int nw, const int64_t b[4],
 *                    const uint8_t sh[4], int32_t z[4]);
 *
 * Four neurons (rows) at a time: x holds nw packed int16 input pairs (lo in bits 0-15), w holds
 * for each input pair k the four rows' packed weight pairs, w[4k + r], and
 *   acc[r] = b[r] + sum_k lo(w[4k+r]) * lo(x[k]) + hi(w[4k+r]) * hi(x[k]);
 * annfw_dot4_64 returns z[r] = acc[r] >> sh[r] (0 <= sh[r] <= 31) saturated to int32, which the
 * caller clamps further (clamp64(v, lo, hi) == clamp32(sat32(v), lo, hi) for int32 lo, hi).
 * nw is a multiple of 4 (the tables and buffers are padded with zeros).  The sums are exact
 * integers: the plan proves that no partial sum of an int32 row leaves int32, in any order
 * (docs/fixed-point.md); rows that need more accumulate in int64.  Which code runs is chosen per
 * core from the ACLE feature macros: annfw_dot_m4.S (SMLAD / SMLALD, one LDM of four weight
 * pairs per input pair) where __ARM_FEATURE_DSP and Thumb-2 are present and ANNFW_PORTABLE is
 * not defined, else the portable C of annfw_dot.c (host, Cortex-M0/M0+/M3), the same integers. */
#ifndef ANNFW_DOT_H
#define ANNFW_DOT_H

#include <stdint.h>

void annfw_dot4_32(const int32_t *w, const int32_t *x, int nw, const int32_t b[4], int32_t acc[4]);
void annfw_dot4_64(const int32_t *w, const int32_t *x, int nw, const int64_t b[4], const uint8_t sh[4],
                   int32_t z[4]);

#endif /* ANNFW_DOT_H */
