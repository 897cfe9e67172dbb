/*
 * semihost_calls.c - the ARM semihosting calls themselves (BKPT 0xAB), shared by both stdio
 * layers on top of them: semihost.c (newlib's system calls) and semihost_raw.c (the raw
 * 1 KiB-buffered stdio of the Cortex-M0).  Every core links this file (codegen/targets/cores.py).
 */
#include "semihost.h"

#include <string.h>

#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

int32_t semihost_call(uint32_t op, void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return (int32_t)r0;
}

int32_t semihost_open(const char *path, uint32_t mode)
{
    uint32_t block[3];
    block[0] = (uint32_t)(uintptr_t)path;
    block[1] = mode;
    block[2] = (uint32_t)strlen(path);
    return semihost_call(SEMIHOST_SYS_OPEN, block);
}

size_t semihost_write(int32_t handle, const void *buf, size_t len)
{
    uint32_t block[3];
    int32_t left;
    block[0] = (uint32_t)handle;
    block[1] = (uint32_t)(uintptr_t)buf;
    block[2] = (uint32_t)len;
    left = semihost_call(SEMIHOST_SYS_WRITE, block); /* bytes NOT written */
    if (left < 0 || (size_t)left > len) {
        return 0;
    }
    return len - (size_t)left;
}

size_t semihost_read(int32_t handle, void *buf, size_t len)
{
    uint32_t block[3];
    int32_t left;
    block[0] = (uint32_t)handle;
    block[1] = (uint32_t)(uintptr_t)buf;
    block[2] = (uint32_t)len;
    left = semihost_call(SEMIHOST_SYS_READ, block); /* bytes NOT read */
    if (left < 0 || (size_t)left > len) {
        return 0;
    }
    return len - (size_t)left;
}

void semihost_puts(const char *s)
{
    (void)semihost_call(SEMIHOST_SYS_WRITE0, (void *)(uintptr_t)s);
}

void semihost_exit(int status)
{
    uint32_t block[2];
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)status;
    (void)semihost_call(SEMIHOST_SYS_EXIT_EXTENDED, block);
    /* A host without SYS_EXIT_EXTENDED: fall back to the plain call. */
    (void)semihost_call(SEMIHOST_SYS_EXIT, (void *)(uintptr_t)ADP_STOPPED_APPLICATION_EXIT);
    for (;;) {
        __asm__ volatile("bkpt 0");
    }
}

/* Find "key" followed by a path in the command line; copy the path to out. */
static int cmdline_path(const char *cmdline, const char *key, char *out, size_t out_len)
{
    size_t key_len = strlen(key);
    const char *p = cmdline;
    while (*p != '\0') {
        const char *end;
        while (*p == ' ') {
            p++;
        }
        end = p;
        while (*end != '\0' && *end != ' ') {
            end++;
        }
        if ((size_t)(end - p) > key_len && strncmp(p, key, key_len) == 0) {
            size_t n = (size_t)(end - p) - key_len;
            if (n >= out_len) {
                return 0;
            }
            memcpy(out, p + key_len, n);
            out[n] = '\0';
            return 1;
        }
        p = end;
    }
    return 0;
}

void semihost_bind_std(int32_t handle[3], uint8_t is_tty[3], char *cmdline, size_t cmdline_len, char *path,
                       size_t path_len)
{
    static const char *const keys[3] = {"annfw-stdin=", "annfw-stdout=", "annfw-stderr="};
    static const uint32_t file_mode[3] = {1u, 5u, 5u};  /* rb, wb, wb */
    static const uint32_t tty_mode[3] = {0u, 4u, 8u};   /* ":tt" r, w, a */
    uint32_t block[2];
    int i;

    block[0] = (uint32_t)(uintptr_t)cmdline;
    block[1] = (uint32_t)cmdline_len - 1u;
    if (semihost_call(SEMIHOST_SYS_GET_CMDLINE, block) != 0) {
        cmdline[0] = '\0';
    }
    cmdline[cmdline_len - 1u] = '\0';
    for (i = 0; i < 3; i++) {
        if (cmdline_path(cmdline, keys[i], path, path_len)) {
            handle[i] = semihost_open(path, file_mode[i]);
            is_tty[i] = 0;
            if (handle[i] < 0) {
                semihost_puts("annfw: semihosting cannot open ");
                semihost_puts(path);
                semihost_puts("\n");
            }
        } else {
            handle[i] = semihost_open(":tt", tty_mode[i]);
            is_tty[i] = 1;
        }
    }
}
