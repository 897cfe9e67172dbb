/* annfw_dot.h - the looped layer kernels of annfw's wide layers, shared by every model.
 *
 * void annfw_dot32_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
 * void annfw_dot64_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
 * void annfw_dot32_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);
 * void annfw_dot64_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);
 *
 * One call runs ng groups of rows (neurons) of one layer over the same nw words of x, each word a
 * packed int16 pair of inputs (lo in bits 0-15); nw is even and at least 2 (the inputs are padded
 * with zeros, their weights are 0).  w is one stream of int32 words, group after group:
 *   int32 group (four rows): b0 b1 b2 b3, then for each input pair k the four rows' packed weight
 *     pairs (4k + r), then s0 s1 s2 s3;  acc_r = b_r + sum_k lo*lo + hi*hi, exactly (the plan
 *     proves that no partial sum leaves int32), and z_r = acc_r >> s_r;
 *   int64 group (two rows): b0 (lo word, hi word) b1 (lo, hi), then for each two input pairs
 *     k, k+1 the words r0(k) r0(k+1) r1(k) r1(k+1), then s0, 32 - s0, s1, 32 - s1;
 *     acc_r is int64 and z_r = sat32(acc_r >> s_r).
 * The biases already hold the rounding term 2^(s-1) of annfw_rshift_rnd; 0 <= s <= 31.
 * *_z write z per row (four, or two, per group); *_tanh write annfw_tanh_q16_q15(z) of the rows as
 * packed pairs (two words, or one, per group), for a layer whose plan proves |z| <= 2^29 (so the
 * clamp of the C is the identity) and, for int64 rows, that z fits int32 unsaturated.
 * Which code runs is chosen per core from the ACLE feature macros: annfw_dot_m4.S (SMLAD / SMLALD,
 * LDM of four weight pairs) where __ARM_FEATURE_DSP and Thumb-2 are present and ANNFW_PORTABLE is
 * not defined, else the portable C of annfw_dot.c (host, Cortex-M0/M0+/M3), the same integers. */
#ifndef ANNFW_DOT_H
#define ANNFW_DOT_H

#include <stdint.h>

void annfw_dot32_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
void annfw_dot64_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
void annfw_dot32_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);
void annfw_dot64_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);

#endif /* ANNFW_DOT_H */
