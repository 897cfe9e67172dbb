/*
 * annfw_raw_stdio.h - stdin/stdout/stderr without newlib's stdio (qemu-m0, 16 KiB of SRAM).
 *
 * Forced into every object of the M0 build (-include): after <stdio.h> it points
 * stdin, stdout and stderr at three small handles of semihost_raw.c, whose fread,
 * fwrite and fflush are raw semihosting SYS_READ/SYS_WRITE through 1 KiB buffers.
 * newlib's FILE machinery (its reent structure, 16 KiB stdio buffers, malloc) is
 * then never linked, and a runner written for the host builds unchanged.  Only
 * fread, fwrite and fflush are provided: anything else of stdio fails to link
 * (no _write system call), rather than pulling newlib's stdio in.
 */
#ifndef ANNFW_RAW_STDIO_H
#define ANNFW_RAW_STDIO_H
#ifndef __ASSEMBLER__ /* forced into .S kernels too: nothing for them here */

#include <stdio.h>

typedef struct annfw_raw_file {
    int fd;
} annfw_raw_file;

extern annfw_raw_file annfw_raw_std[3];

#undef stdin
#undef stdout
#undef stderr
#define stdin ((FILE *)(void *)&annfw_raw_std[0])
#define stdout ((FILE *)(void *)&annfw_raw_std[1])
#define stderr ((FILE *)(void *)&annfw_raw_std[2])

/* Flush stdout and stderr, then leave the emulator with this status. */
void annfw_raw_exit(int status) __attribute__((noreturn));

#endif /* __ASSEMBLER__ */
#endif
