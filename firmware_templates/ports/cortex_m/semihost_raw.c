/*
 * semihost_raw.c - semihosting calls and raw stdio for the Cortex-M0 (qemu-m0, microbit).
 *
 * The micro:bit has 16 KiB of SRAM: newlib's stdio (a reent structure of about
 * 1 KiB, FILE buffers of the block size, malloc) does not belong there.  With
 * annfw_raw_stdio.h forced into every object, a runner's fread/fwrite/fflush on
 * stdin/stdout/stderr land here: SYS_READ and SYS_WRITE on the host files named
 * on the semihosting command line (annfw-stdin=PATH annfw-stdout=PATH
 * annfw-stderr=PATH, as semihost.c binds them; the console ":tt" otherwise),
 * through one 1 KiB read buffer and one 1 KiB write buffer.  A transfer of a
 * buffer or more goes straight between the caller's memory and the host.
 */
#include "annfw_raw_stdio.h"
#include "semihost.h"

#include <string.h>

#define RAW_BUF 1024u
#define CMDLINE_MAX 256

annfw_raw_file annfw_raw_std[3] = {{0}, {1}, {2}};

/* ---- fd 0/1/2 binding (as semihost.c) ------------------------------------ */

static int32_t std_handle[3] = {-1, -1, -1};
static int stdio_ready;

void semihost_stdio_init(void)
{
    char cmdline[CMDLINE_MAX];
    char path[CMDLINE_MAX];
    uint8_t is_tty[3];

    if (stdio_ready) {
        return;
    }
    stdio_ready = 1;
    semihost_bind_std(std_handle, is_tty, cmdline, sizeof cmdline, path, sizeof path);
}

/* ---- fread / fwrite / fflush --------------------------------------------- */

static unsigned char rbuf[RAW_BUF];
static size_t rpos, rlen;
static unsigned char wbuf[RAW_BUF];
static size_t wlen;
static int wfd = -1; /* whose bytes wbuf holds */

static int fd_of(const FILE *fp)
{
    const annfw_raw_file *f = (const annfw_raw_file *)(const void *)fp;
    return (f >= &annfw_raw_std[0] && f <= &annfw_raw_std[2]) ? f->fd : -1;
}

static int flush_fd(void)
{
    int ok = 1;
    if (wfd >= 0 && wlen > 0u) {
        ok = semihost_write(std_handle[wfd], wbuf, wlen) == wlen;
    }
    wlen = 0u;
    return ok ? 0 : -1;
}

size_t fread(void *restrict ptr, size_t size, size_t nmemb, FILE *restrict stream)
{
    unsigned char *p = (unsigned char *)ptr;
    size_t want;
    size_t got = 0;
    if (fd_of(stream) != 0 || size == 0u || nmemb == 0u) {
        return 0;
    }
    semihost_stdio_init();
    want = size * nmemb;
    while (got < want) {
        size_t n;
        if (rpos < rlen) { /* what the buffer holds first */
            n = rlen - rpos;
            if (n > want - got) {
                n = want - got;
            }
            memcpy(p + got, rbuf + rpos, n);
            rpos += n;
            got += n;
            continue;
        }
        if (want - got >= RAW_BUF) { /* a buffer or more: straight into the caller's memory */
            n = semihost_read(std_handle[0], p + got, (want - got) / RAW_BUF * RAW_BUF);
            got += n;
        } else {
            n = semihost_read(std_handle[0], rbuf, RAW_BUF);
            rpos = 0u;
            rlen = n;
        }
        if (n == 0u) {
            break; /* end of file */
        }
    }
    return got / size;
}

size_t fwrite(const void *restrict ptr, size_t size, size_t nmemb, FILE *restrict stream)
{
    const unsigned char *p = (const unsigned char *)ptr;
    int fd = fd_of(stream);
    size_t len;
    size_t done = 0;
    if (fd < 1 || size == 0u || nmemb == 0u) {
        return 0;
    }
    semihost_stdio_init();
    len = size * nmemb;
    if (fd != wfd) {
        (void)flush_fd();
        wfd = fd;
    }
    while (done < len) {
        size_t n;
        if (wlen == 0u && len - done >= RAW_BUF) {
            n = semihost_write(std_handle[fd], p + done, len - done);
            done += n;
            if (n == 0u) {
                break;
            }
            continue;
        }
        n = RAW_BUF - wlen;
        if (n > len - done) {
            n = len - done;
        }
        memcpy(wbuf + wlen, p + done, n);
        wlen += n;
        done += n;
        if (wlen == RAW_BUF && flush_fd() != 0) {
            break;
        }
    }
    if (fd == 2) {
        (void)flush_fd(); /* stderr unbuffered, as on the host */
    }
    return done / size;
}

int fflush(FILE *stream)
{
    int fd = stream == NULL ? wfd : fd_of(stream);
    if (fd < 0 || fd != wfd) {
        return 0;
    }
    return flush_fd();
}

void annfw_raw_exit(int status)
{
    (void)flush_fd();
    semihost_exit(status);
}

/* Unhandled exception (see startup_nrf51.c): leave the emulator with 128 + vector. */
void port_fault(uint32_t vector);
void port_fault(uint32_t vector)
{
    semihost_puts("annfw: unhandled exception\n");
    semihost_exit(128 + (int)(vector & 0x7Fu));
}
