/* annfw_dot_m4.S - the kernels of annfw_dot.h for ARMv7E-M (Cortex-M4/M7/M33 with DSP).
 * Assembled only where the DSP extension is present and ANNFW_PORTABLE is not defined;
 * annfw_dot.c computes the same integers elsewhere.  nw is a multiple of 4.
 *
 * Per input pair: one LDR of the activation pair, one LDM of the four rows' weight pairs,
 * four SMLAD (int32) - 6 instructions per 8 MACs, 0.75 - plus the loop (2 per 4 pairs).
 * int64 rows: two LDM of two pairs and four SMLALD (dual 16x16 multiply-accumulate into 64
 * bits, the same one instruction as SMLAD), 7 per 8 MACs; eight accumulator registers leave
 * room for two weight registers only. */
#if defined(__ARM_FEATURE_DSP) && defined(__thumb2__) && !defined(ANNFW_PORTABLE)
    .syntax unified
    .thumb
    .text

/* void annfw_dot4_32(const int32_t *w, const int32_t *x, int nw, const int32_t b[4], int32_t acc[4]) */
    .align 2
    .global annfw_dot4_32
    .type annfw_dot4_32, %function
    .thumb_func
annfw_dot4_32:
    push    {r4-r10, lr}
    ldm     r3, {r4, r5, r6, r7}            /* b */
    add     r2, r1, r2, lsl #2              /* end of x */
.macro ANNFW_DOT32_PAIR
    ldr     r12, [r1], #4
    ldm     r0!, {r8, r9, r10, lr}
    smlad   r4, r8, r12, r4
    smlad   r5, r9, r12, r5
    smlad   r6, r10, r12, r6
    smlad   r7, lr, r12, r7
.endm
1:
    ANNFW_DOT32_PAIR
    ANNFW_DOT32_PAIR
    ANNFW_DOT32_PAIR
    ANNFW_DOT32_PAIR
    cmp     r1, r2
    bne     1b
    ldr     r3, [sp, #32]                   /* acc (5th argument) */
    stm     r3, {r4, r5, r6, r7}
    pop     {r4-r10, pc}
    .size annfw_dot4_32, .-annfw_dot4_32

/* void annfw_dot4_64(const int32_t *w, const int32_t *x, int nw, const int64_t b[4],
 *                    const uint8_t sh[4], int32_t z[4]) */
    .align 2
    .global annfw_dot4_64
    .type annfw_dot4_64, %function
    .thumb_func
annfw_dot4_64:
    push    {r3-r11, lr}
    ldm     r3, {r4-r11}                    /* b: lo0 hi0 lo1 hi1 lo2 hi2 lo3 hi3 */
    add     r2, r1, r2, lsl #2
.macro ANNFW_DOT64_PAIR
    ldr     r12, [r1], #4
    ldm     r0!, {r3, lr}
    smlald  r4, r5, r3, r12
    smlald  r6, r7, lr, r12
    ldm     r0!, {r3, lr}
    smlald  r8, r9, r3, r12
    smlald  r10, r11, lr, r12
.endm
1:
    ANNFW_DOT64_PAIR
    ANNFW_DOT64_PAIR
    ANNFW_DOT64_PAIR
    ANNFW_DOT64_PAIR
    cmp     r1, r2
    bne     1b
    ldr     r0, [sp, #40]                   /* sh (5th argument) */
    ldr     r1, [sp, #44]                   /* z (6th argument) */
/* z = sat32((hi:lo) >> s), 0 <= s <= 31: lo' = lo >>> s | hi << (32 - s) (0 for s = 0), hi' = hi >> s;
 * it fits int32 iff hi' is the sign of lo', else it saturates to hi' < 0 ? INT32_MIN : INT32_MAX */
.macro ANNFW_SHR64 lo, hi
    ldrb    r12, [r0], #1
    rsb     r2, r12, #32
    lsr     \lo, \lo, r12
    lsl     r3, \hi, r2
    orr     \lo, \lo, r3
    asr     \hi, \hi, r12
    cmp     \hi, \lo, asr #31
    itt     ne
    mvnne   r3, \hi, asr #31
    eorne   \lo, r3, #0x80000000
.endm
    ANNFW_SHR64 r4, r5
    ANNFW_SHR64 r6, r7
    ANNFW_SHR64 r8, r9
    ANNFW_SHR64 r10, r11
    stm     r1, {r4, r6, r8, r10}
    pop     {r3-r11, pc}
    .size annfw_dot4_64, .-annfw_dot4_64
#endif
#if defined(__ELF__) && !(defined(__ARM_FEATURE_DSP) && defined(__thumb2__))
    .section .note.GNU-stack,"",%progbits
#endif
