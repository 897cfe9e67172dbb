/*
 * semihost.c - semihosting calls and the newlib system calls on top of them.
 *
 * Only what newlib's stdio, malloc and exit need is implemented.  fd 0, 1, 2
 * are the program's stdin, stdout, stderr; see semihost.h for how they are
 * bound.  _fstat reports regular files with a 16 KiB block size, so newlib
 * allocates large stdio buffers and a block of 10^5 vectors costs a few hundred
 * semihosting calls rather than one per record.
 */
#include "semihost.h"

#include <errno.h>
#include <string.h>
#include <sys/stat.h>

#undef errno
extern int errno;

#define SEMIHOST_IO_BLOCK 16384
#define CMDLINE_MAX 512

/* ---- fd 0/1/2 binding ---------------------------------------------------- */

static int32_t std_handle[3] = {-1, -1, -1};
static uint8_t std_is_tty[3];
static int stdio_ready;
static char cmdline[CMDLINE_MAX];

/* Find "key" followed by a path in the command line; copy the path to out. */
static int cmdline_path(const char *key, char *out, size_t out_len)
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

void semihost_stdio_init(void)
{
    static const char *const keys[3] = {"annfw-stdin=", "annfw-stdout=", "annfw-stderr="};
    static const uint32_t file_mode[3] = {1u, 5u, 5u};  /* rb, wb, wb */
    static const uint32_t tty_mode[3] = {0u, 4u, 8u};   /* ":tt" r, w, a */
    uint32_t block[2];
    char path[CMDLINE_MAX];
    int i;

    if (stdio_ready) {
        return;
    }
    stdio_ready = 1;
    block[0] = (uint32_t)(uintptr_t)cmdline;
    block[1] = CMDLINE_MAX - 1u;
    if (semihost_call(SEMIHOST_SYS_GET_CMDLINE, block) != 0) {
        cmdline[0] = '\0';
    }
    cmdline[CMDLINE_MAX - 1] = '\0';
    for (i = 0; i < 3; i++) {
        if (cmdline_path(keys[i], path, sizeof path)) {
            std_handle[i] = semihost_open(path, file_mode[i]);
            std_is_tty[i] = 0;
            if (std_handle[i] < 0) {
                semihost_puts("annfw: semihosting cannot open ");
                semihost_puts(path);
                semihost_puts("\n");
            }
        } else {
            std_handle[i] = semihost_open(":tt", tty_mode[i]);
            std_is_tty[i] = 1;
        }
    }
}

/* ---- newlib system calls ------------------------------------------------- */

int _read(int fd, char *buf, int len);
int _write(int fd, const char *buf, int len);
int _close(int fd);
int _lseek(int fd, int off, int whence);
int _fstat(int fd, struct stat *st);
int _isatty(int fd);
void *_sbrk(ptrdiff_t incr);
int _kill(int pid, int sig);
int _getpid(void);
void _exit(int status) __attribute__((noreturn));

static int32_t handle_of(int fd)
{
    semihost_stdio_init();
    if (fd < 0 || fd > 2) {
        return -1;
    }
    return std_handle[fd];
}

int _read(int fd, char *buf, int len)
{
    int32_t h = handle_of(fd);
    if (h < 0 || len < 0) {
        errno = EBADF;
        return -1;
    }
    return (int)semihost_read(h, buf, (size_t)len);
}

int _write(int fd, const char *buf, int len)
{
    int32_t h = handle_of(fd);
    if (h < 0 || len < 0) {
        errno = EBADF;
        return -1;
    }
    return (int)semihost_write(h, buf, (size_t)len);
}

int _close(int fd)
{
    (void)fd;
    return 0;
}

int _lseek(int fd, int off, int whence)
{
    (void)fd;
    (void)off;
    (void)whence;
    errno = ESPIPE;
    return -1;
}

int _fstat(int fd, struct stat *st)
{
    memset(st, 0, sizeof *st);
    if (handle_of(fd) < 0) {
        errno = EBADF;
        return -1;
    }
    if (std_is_tty[fd]) {
        st->st_mode = S_IFCHR;
    } else {
        st->st_mode = S_IFREG;
        st->st_blksize = SEMIHOST_IO_BLOCK;
    }
    return 0;
}

int _isatty(int fd)
{
    if (handle_of(fd) < 0) {
        return 0;
    }
    return std_is_tty[fd];
}

extern uint8_t __heap_start__[];
extern uint8_t __heap_end__[];

void *_sbrk(ptrdiff_t incr)
{
    static uint8_t *brk;
    uint8_t *prev;
    if (brk == NULL) {
        brk = __heap_start__;
    }
    if (incr > __heap_end__ - brk || incr < __heap_start__ - brk) {
        errno = ENOMEM;
        return (void *)-1;
    }
    prev = brk;
    brk += incr;
    return prev;
}

int _kill(int pid, int sig)
{
    (void)pid;
    (void)sig;
    errno = EINVAL;
    return -1;
}

int _getpid(void)
{
    return 1;
}

void _exit(int status)
{
    semihost_exit(status);
}

/* Unhandled exception (see startup.c): leave the emulator with 128 + vector. */
void port_fault(uint32_t vector);
void port_fault(uint32_t vector)
{
    semihost_puts("annfw: unhandled exception\n");
    semihost_exit(128 + (int)(vector & 0x7Fu));
}
