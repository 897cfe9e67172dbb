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
 * The ARMv6-M stream (ANNFW_DOT_V6M, below) holds the same integers with every weight in a word of
 * its own, for a core whose only multiply is MULS (no packed pairs to unpack per row):
 *   int32 group: b0 b1 b2 b3, then for each input pair k the rows' weights lo, hi of row 0, of
 *     row 1, 2, 3 (eight words), then s0 s1 s2 s3;
 *   int64 group: L0 H0 L1 H1 (bias_r = H_r * 2^32 + L_r, L_r the signed low word), then for each
 *     input pair lo, hi of row 0, of row 1 (four words), then s0, 32 - s0, s1, 32 - s1.
 * ANNFW_DOT_W32(nw) / ANNFW_DOT_W64(nw): the words of one group of the stream in use; a model
 * holds both streams and compiles the one of its core.
 * Which code runs is chosen per core from the ACLE feature macros, unless ANNFW_PORTABLE is defined
 * (then the portable C everywhere): annfw_dot_m4.S where Thumb-2 is present with the DSP extension
 * (Cortex-M4/M7/M33: SMLAD / SMLALD, LDM of four weight pairs) or on ARMv7-M without it (Cortex-M3:
 * MLA / SMLAL on the halves; ANNFW_DOT_V7M); annfw_dot_v6m.S on ARMv6-M (Cortex-M0/M0+: MULS, the
 * ARMv6-M stream; ANNFW_DOT_V6M); else the portable C of annfw_dot.c (host), the same integers.
 * This header is also read by the assembly files (__ASSEMBLER__: the macros only). */
#ifndef ANNFW_DOT_H
#define ANNFW_DOT_H

#if defined(__thumb2__) && (defined(__ARM_FEATURE_DSP) || defined(__ARM_ARCH_7M__)) && !defined(ANNFW_PORTABLE)
#define ANNFW_DOT_V7M 1
#else
#define ANNFW_DOT_V7M 0
#endif

#if defined(__ARM_ARCH_6M__) && !defined(ANNFW_PORTABLE)
#define ANNFW_DOT_V6M 1
#define ANNFW_DOT_W32(nw) (8 + 8 * (nw))
#define ANNFW_DOT_W64(nw) (8 + 4 * (nw))
#else
#define ANNFW_DOT_V6M 0
#define ANNFW_DOT_W32(nw) (8 + 4 * (nw))
#define ANNFW_DOT_W64(nw) (8 + 2 * (nw))
#endif

#ifndef __ASSEMBLER__
#include <stdint.h>

void annfw_dot32_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
void annfw_dot64_tanh(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *out);
void annfw_dot32_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);
void annfw_dot64_z(const int32_t *w, const int32_t *x, int nw, int ng, int32_t *z);
#endif

#endif /* ANNFW_DOT_H */
