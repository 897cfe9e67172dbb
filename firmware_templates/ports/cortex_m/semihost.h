/*
 * semihost.h - ARM semihosting for batch runs (Cortex-M, BKPT 0xAB).
 *
 * The debugger or emulator (QEMU with -semihosting-config enable=on,target=native)
 * services these calls.  Together with semihost.c they carry newlib's stdio:
 * fd 0/1/2 are bound at start-up to the paths named on the semihosting command
 * line ("annfw-stdin=PATH annfw-stdout=PATH annfw-stderr=PATH"), or to the
 * host console ":tt" when a path is not given.  A plain int main(void) that
 * uses fread(stdin)/fwrite(stdout) therefore runs unchanged on the host and
 * on the target, and reads end with a true end-of-file.
 */
#ifndef ANNFW_SEMIHOST_H
#define ANNFW_SEMIHOST_H

#include <stddef.h>
#include <stdint.h>

#define SEMIHOST_SYS_OPEN 0x01
#define SEMIHOST_SYS_CLOSE 0x02
#define SEMIHOST_SYS_WRITE0 0x04
#define SEMIHOST_SYS_WRITE 0x05
#define SEMIHOST_SYS_READ 0x06
#define SEMIHOST_SYS_FLEN 0x0C
#define SEMIHOST_SYS_GET_CMDLINE 0x15
#define SEMIHOST_SYS_EXIT 0x18
#define SEMIHOST_SYS_EXIT_EXTENDED 0x20

/* One semihosting call: op in r0, parameter block address in r1. */
int32_t semihost_call(uint32_t op, void *arg);

/* Open a host file; mode is the semihosting mode index (0 "r", 1 "rb", 4 "w", 5 "wb", 8 "a").
 * Returns a host handle or -1. */
int32_t semihost_open(const char *path, uint32_t mode);
/* Write len bytes; returns the number of bytes written. */
size_t semihost_write(int32_t handle, const void *buf, size_t len);
/* Read up to len bytes; returns the number read (0 at end of file). */
size_t semihost_read(int32_t handle, void *buf, size_t len);
/* Write a NUL-terminated string to the host console. */
void semihost_puts(const char *s);
/* Stop the emulator with this exit status (QEMU exits with it). */
void semihost_exit(int status) __attribute__((noreturn));

/* Bind handle[0..2] to the paths the semihosting command line names ("annfw-stdin=PATH ..."), else to
 * the console ":tt" (is_tty set); cmdline and path are the caller's buffers (semihost_calls.c). */
void semihost_bind_std(int32_t handle[3], uint8_t is_tty[3], char *cmdline, size_t cmdline_len, char *path,
                       size_t path_len);

/* Bind fd 0/1/2 (called by the startup code before main; idempotent). */
void semihost_stdio_init(void);

#endif
