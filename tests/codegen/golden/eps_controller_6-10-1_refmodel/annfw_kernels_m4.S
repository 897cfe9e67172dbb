/* annfw_kernels_m4.S - hand-scheduled Cortex-M4 (ARMv7E-M) kernels, shared by every model.
 * Assembled only where the DSP extension is present and ANNFW_PORTABLE is not defined; the
 * C fallback in each model's .c computes the same integers (see docs/fixed-point.md).
 *
 * int32_t annfw_m4_tanh_pairs3(const int32_t *rows, const int32_t *rows_end,
 *                              const int32_t x[3], const int32_t *wout, int32_t acc);
 *
 * A hidden tanh layer with 5 or 6 inputs (three packed input words x) fused with a
 * single output neuron.  rows holds, per hidden neuron, {bias + 2^(shift-1), w01, w23,
 * w45, shift}, two neurons per pair; wout holds the output weight pair of each pair.
 * For each pair: z = (bias + smlad...) >> shift, h = annfw_tanh_q16_q15(z), and
 * acc = smlad(wout, pack16(h0, h1), acc).  Returns acc.
 */
#if defined(__ARM_FEATURE_DSP) && defined(__thumb2__) && !defined(ANNFW_PORTABLE)
    .syntax unified
    .thumb
    .text
    .align 2
    .global annfw_m4_tanh_pairs3
    .type annfw_m4_tanh_pairs3, %function
    .thumb_func
annfw_m4_tanh_pairs3:
    push    {r4-r11, lr}
    ldr     r12, [sp, #36]          /* acc (5th argument) */
    ldm     r2, {r4, r5, r6}        /* x0 x1 x2 */
    ldr     lr, =annfw_tanh_table

/* one neuron: z in r7, result in \y (r10 or r2); uses r7-r11 */
.macro ANNFW_NEURON y
    ldm     r0!, {r7, r8, r9, r10, r11}     /* bias, w01, w23, w45, shift */
    smlad   r7, r8, r4, r7
    smlad   r7, r9, r5, r7
    smlad   r7, r10, r6, r7
    asr     r7, r7, r11                     /* z (Q16) */
    eor     r8, r7, r7, asr #31
    sub     r8, r8, r7, asr #31             /* |z| <= 2^29 */
    usat    r8, #20, r8, lsl #1             /* a2 = usat(2|z|, 20) */
    lsr     r9, r8, #15
    add     r9, lr, r9, lsl #3              /* segment's coefficients */
    ubfx    r8, r8, #0, #15                 /* t15 */
    ldrsh   r10, [r9, #6]                   /* D */
    ldrsh   r11, [r9, #4]                   /* C */
    smlawb  r10, r10, r8, r11
    ldrsh   r11, [r9, #2]                   /* B */
    smlawb  r10, r10, r8, r11
    ldrsh   r11, [r9]                       /* A */
    smlawb  r10, r10, r8, r11
    usat    r10, #15, r10
    eor     r10, r10, r7, asr #31
    sub     \y, r10, r7, asr #31            /* restore the sign of z */
.endm

1:
    ANNFW_NEURON r2
    ANNFW_NEURON r10
    pkhbt   r2, r2, r10, lsl #16            /* pack16(h0, h1) */
    ldr     r11, [r3], #4
    smlad   r12, r11, r2, r12
    cmp     r0, r1
    bne     1b
    mov     r0, r12
    pop     {r4-r11, pc}
    .ltorg
    .size annfw_m4_tanh_pairs3, .-annfw_m4_tanh_pairs3
#endif
#if defined(__ELF__) && !(defined(__ARM_FEATURE_DSP) && defined(__thumb2__))
    .section .note.GNU-stack,"",%progbits
#endif
