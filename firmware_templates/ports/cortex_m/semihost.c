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

void semihost_stdio_init(void)
{
    char path[CMDLINE_MAX];

    if (stdio_ready) {
        return;
    }
    stdio_ready = 1;
    semihost_bind_std(std_handle, std_is_tty, cmdline, sizeof cmdline, path, sizeof path);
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
