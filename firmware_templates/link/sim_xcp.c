/*
 * sim_xcp.c - XCP on TCP/UDP/CAN for the simulated host target (sim_xcp.h, docs/xcp.md).
 */
#define _POSIX_C_SOURCE 200809L
#include "sim_xcp.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

static int nonblock(int fd)
{
    int fl = fcntl(fd, F_GETFL, 0);
    return fl < 0 ? -1 : fcntl(fd, F_SETFL, fl | O_NONBLOCK);
}

static int open_can(sim_xcp_t *s, const char *spec)
{
    long fd;
    char *end;
    s->can = 1;
    s->can_fd = -1;
    if (spec[3] == '\0') return 0;                      /* "can": the link's line stream */
    fd = strtol(spec + 4, &end, 10);
    if (spec[3] != ':' || *end != '\0' || end == spec + 4 || fd < 3 || fd > 1023 || nonblock((int)fd) != 0) {
        fprintf(stderr, "sim_drive: --xcp: expected can or can:FD (FD an open file descriptor >= 3), got '%s'\n", spec);
        return -1;
    }
    s->can = 2;
    s->can_fd = (int)fd;
    return 0;
}

uint8_t sim_xcp_max_cto(const sim_xcp_t *s)
{
    return (uint8_t)(s->can ? ANNFW_XCP_CAN_MAX_CTO : ANNFW_XCP_ETH_MAX_CTO);
}

uint16_t sim_xcp_max_dto(const sim_xcp_t *s)
{
    return (uint16_t)(s->can ? ANNFW_XCP_CAN_MAX_DTO : ANNFW_XCP_ETH_MAX_DTO);
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

int sim_xcp_parse_line(const char *line, size_t n, uint32_t *id, uint8_t *ext, uint8_t *data, uint8_t *dlc)
{
    size_t i = 0;
    unsigned k, len;
    uint32_t v = 0;
    while (i < n && i < 8u && hexval(line[i]) >= 0) {
        v = (v << 4) | (uint32_t)hexval(line[i]);
        i++;
    }
    if ((i != 3u && i != 8u) || i >= n || line[i] != ' ') return -1;
    if ((i == 3u && v > 0x7FFu) || v > 0x1FFFFFFFu) return -1;
    *ext = (uint8_t)(i == 8u);
    i++;
    if (i >= n || line[i] < '0' || line[i] > '8') return -1;
    len = (unsigned)(line[i] - '0');
    i++;
    if (len > 0u) {
        if (i >= n || line[i] != ' ') return -1;
        i++;
    }
    for (k = 0; k < len; k++) {
        int hi, lo;
        if (i + 2u > n) return -1;
        hi = hexval(line[i]);
        lo = hexval(line[i + 1u]);
        if (hi < 0 || lo < 0) return -1;
        data[k] = (uint8_t)(hi * 16 + lo);
        i += 2u;
    }
    *id = v;
    *dlc = (uint8_t)len;
    return 0;
}

void sim_xcp_can_frame(sim_xcp_t *s, annfw_xcp_t *x, uint32_t id, uint8_t ext, const uint8_t *data, uint8_t dlc)
{
    if (!ext || id != ANNFW_XCP_CAN_ID_CMD || dlc == 0u) return;   /* not the master's CMD object */
    s->can_rx_frames++;
    annfw_xcp_rx_cto(x, data, dlc);
}

/* the packet as a line "IIIIIIII N HEX\n" into s->tx */
static void can_format(sim_xcp_t *s, const uint8_t *pkt, uint16_t n)
{
    static const char hex[] = "0123456789ABCDEF";
    uint16_t k = 0, i;
    for (i = 0; i < 8u; i++) s->tx[k++] = (uint8_t)hex[(ANNFW_XCP_CAN_ID_RES >> (28u - 4u * i)) & 0xFu];
    s->tx[k++] = ' ';
    s->tx[k++] = (uint8_t)('0' + n);
    if (n > 0u) s->tx[k++] = ' ';
    for (i = 0; i < n; i++) {
        s->tx[k++] = (uint8_t)hex[pkt[i] >> 4];
        s->tx[k++] = (uint8_t)hex[pkt[i] & 0xFu];
    }
    s->tx[k++] = '\n';
    s->tx_len = k;
    s->tx_off = 0;
}

/* CAN: write s->tx from tx_off; 1 when all of it went out, 0 when the fd would block (can:FD) */
static int can_flush(sim_xcp_t *s)
{
    const int fd = s->can == 2 ? s->can_fd : 1;
    while (s->tx_off < s->tx_len) {
        ssize_t w = write(fd, s->tx + s->tx_off, (size_t)(s->tx_len - s->tx_off));
        if (w < 0) {
            if (errno == EINTR) continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) return 0;
            s->tx_dropped++;      /* the harness is gone: the frame is lost, as on a bus without a receiver */
            break;
        }
        s->tx_off = (uint16_t)(s->tx_off + (size_t)w);
    }
    s->tx_len = s->tx_off = 0;
    s->tx_msgs++;
    return 1;
}

static void can_service(sim_xcp_t *s, annfw_xcp_t *x)
{
    uint8_t pkt[ANNFW_XCP_CAN_MAX_DTO > ANNFW_XCP_CAN_MAX_CTO ? ANNFW_XCP_CAN_MAX_DTO : ANNFW_XCP_CAN_MAX_CTO];
    unsigned spins = 0;
    if (s->can == 3) return;
    if (s->can == 2) {
        char buf[512];
        for (;;) {
            ssize_t n = read(s->can_fd, buf, sizeof buf), j;
            if (n == 0) {          /* the harness closed its end: the bus is gone */
                close(s->can_fd);
                s->can_fd = -1;
                s->can = 3;
                return;
            }
            if (n < 0) break;      /* nothing now */
            for (j = 0; j < n; j++) {
                if (buf[j] == '\n') {
                    uint32_t id;
                    uint8_t ext, d[8], dlc;
                    if (sim_xcp_parse_line(s->can_rx, s->can_rx_len, &id, &ext, d, &dlc) == 0) {
                        sim_xcp_can_frame(s, x, id, ext, d, dlc);
                    } else {
                        s->can_rx_bad++;
                    }
                    s->can_rx_len = 0;
                } else if (s->can_rx_len < sizeof s->can_rx) {
                    s->can_rx[s->can_rx_len++] = buf[j];
                }
            }
        }
    }
    for (;;) {
        uint16_t n;
        if (s->tx_len != 0u && !can_flush(s)) return;
        n = annfw_xcp_next_packet(x, pkt, (uint16_t)sizeof pkt);
        if (n == 0u) {
            if (annfw_xcp_pending(x) && ++spins < 64) continue;   /* a checksum under way */
            return;
        }
        can_format(s, pkt, n);
    }
}

int sim_xcp_open(sim_xcp_t *s, const char *spec)
{
    char host[64];
    const char *p, *q;
    long port;
    char *end;
    struct sockaddr_in a;
    int one = 1;
    memset(s, 0, sizeof *s);
    s->lfd = -1;
    s->cfd = -1;
    s->can_fd = -1;
    annfw_xcp_eth_init(&s->eth);
    if (strncmp(spec, "can", 3) == 0 && (spec[3] == '\0' || spec[3] == ':')) return open_can(s, spec);
    if (strncmp(spec, "tcp:", 4) == 0) {
        s->udp = 0;
    } else if (strncmp(spec, "udp:", 4) == 0) {
        s->udp = 1;
    } else {
        fprintf(stderr, "sim_drive: --xcp: expected tcp:HOST:PORT, udp:HOST:PORT, can or can:FD, got '%s'\n", spec);
        return -1;
    }
    p = spec + 4;
    q = strrchr(p, ':');
    if (q == NULL || (size_t)(q - p) >= sizeof host || q == p) {
        fprintf(stderr, "sim_drive: --xcp: expected HOST:PORT after '%.4s', got '%s'\n", spec, p);
        return -1;
    }
    memcpy(host, p, (size_t)(q - p));
    host[q - p] = '\0';
    port = strtol(q + 1, &end, 10);
    if (*end != '\0' || port < 1 || port > 65535) {
        fprintf(stderr, "sim_drive: --xcp: expected a port 1..65535, got '%s'\n", q + 1);
        return -1;
    }
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    if (strcmp(host, "localhost") == 0) strcpy(host, "127.0.0.1");
    if (inet_pton(AF_INET, host, &a.sin_addr) != 1) {
        fprintf(stderr, "sim_drive: --xcp: expected an IPv4 address or localhost, got '%s'\n", host);
        return -1;
    }
    s->lfd = socket(AF_INET, s->udp ? SOCK_DGRAM : SOCK_STREAM, 0);
    if (s->lfd < 0 || setsockopt(s->lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0 ||
        bind(s->lfd, (const struct sockaddr *)&a, sizeof a) != 0 || (!s->udp && listen(s->lfd, 1) != 0) ||
        nonblock(s->lfd) != 0) {
        fprintf(stderr, "sim_drive: --xcp %s: %s\n", spec, strerror(errno));
        if (s->lfd >= 0) close(s->lfd);
        s->lfd = -1;
        return -1;
    }
    return 0;
}

int sim_xcp_pollfds(const sim_xcp_t *s, struct pollfd *fds, int max)
{
    int n = 0;
    if (s->can == 2 && n < max) {
        fds[n].fd = s->can_fd;
        fds[n].events = (short)(POLLIN | (s->tx_len ? POLLOUT : 0));
        fds[n].revents = 0;
        n++;
    }
    if (s->lfd >= 0 && n < max) {
        fds[n].fd = s->lfd;
        fds[n].events = POLLIN;
        fds[n].revents = 0;
        n++;
    }
    if (s->cfd >= 0 && n < max) {
        fds[n].fd = s->cfd;
        fds[n].events = (short)(POLLIN | (s->tx_len ? POLLOUT : 0));
        fds[n].revents = 0;
        n++;
    }
    return n;
}

static void drop_connection(sim_xcp_t *s, annfw_xcp_t *x)
{
    if (s->cfd >= 0) close(s->cfd);
    s->cfd = -1;
    s->tx_len = s->tx_off = 0;
    annfw_xcp_eth_init(&s->eth);
    annfw_xcp_reset_session(x);   /* the master is gone: DAQ stops, the next one starts clean */
}

/* TCP: send the message in s->tx (from tx_off); 1 when all of it went out, 0 when it would block */
static int tcp_flush(sim_xcp_t *s, annfw_xcp_t *x)
{
    while (s->tx_off < s->tx_len) {
        ssize_t w = send(s->cfd, s->tx + s->tx_off, (size_t)(s->tx_len - s->tx_off), MSG_NOSIGNAL);
        if (w < 0) {
            if (errno == EINTR) continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) return 0;
            drop_connection(s, x);
            return 0;
        }
        s->tx_off = (uint16_t)(s->tx_off + (size_t)w);
    }
    s->tx_len = s->tx_off = 0;
    s->tx_msgs++;
    return 1;
}

void sim_xcp_service(sim_xcp_t *s, annfw_xcp_t *x)
{
    uint8_t buf[2048];
    unsigned spins = 0;   /* checksum chunks run here without a packet to send (at most 64: 16 KiB) */
    if (s->can) {
        can_service(s, x);
        return;
    }
    if (s->lfd < 0) return;
    if (!s->udp) {
        int fd = accept(s->lfd, NULL, NULL);
        if (fd >= 0) {
            int one = 1;
            drop_connection(s, x);
            s->cfd = fd;
            s->connections++;
            (void)setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
            (void)nonblock(fd);
        }
        if (s->cfd >= 0) {
            for (;;) {
                ssize_t n = recv(s->cfd, buf, sizeof buf, 0);
                if (n > 0) {
                    annfw_xcp_eth_rx(&s->eth, x, buf, (size_t)n);
                    continue;
                }
                if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) drop_connection(s, x);
                break;
            }
        }
        while (s->cfd >= 0) {
            if (s->tx_len == 0u) {
                s->tx_len = annfw_xcp_eth_tx(&s->eth, x, s->tx, (uint16_t)sizeof s->tx);
                s->tx_off = 0;
                if (s->tx_len == 0u && annfw_xcp_pending(x) && ++spins < 64) continue;   /* a checksum */
                if (s->tx_len == 0u) break;
            }
            if (!tcp_flush(s, x)) break;
        }
        return;
    }
    for (;;) {
        struct sockaddr_storage from;
        socklen_t fl = sizeof from;
        ssize_t n = recvfrom(s->lfd, buf, sizeof buf, 0, (struct sockaddr *)&from, &fl);
        if (n < 0) break;
        if (!s->have_peer || fl != s->peer_len || memcmp(&from, s->peer, fl) != 0) {
            if (s->have_peer) annfw_xcp_reset_session(x);   /* another master */
            memcpy(s->peer, &from, fl);
            s->peer_len = (unsigned)fl;
            s->have_peer = 1;
            s->connections++;
        }
        annfw_xcp_eth_rx_datagram(&s->eth, x, buf, (size_t)n);
    }
    while (s->have_peer) {
        if (s->tx_len == 0u) {
            s->tx_len = annfw_xcp_eth_tx(&s->eth, x, s->tx, (uint16_t)sizeof s->tx);
            if (s->tx_len == 0u && annfw_xcp_pending(x) && ++spins < 64) continue;
            if (s->tx_len == 0u) break;
        }
        if (sendto(s->lfd, s->tx, s->tx_len, 0, (const struct sockaddr *)s->peer, (socklen_t)s->peer_len) < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR || errno == ENOBUFS) break;   /* later */
            s->tx_dropped++;      /* any other error: the datagram is lost, as on a wire */
        } else {
            s->tx_msgs++;
        }
        s->tx_len = 0;
    }
}

void sim_xcp_close(sim_xcp_t *s)
{
    if (s->can_fd >= 0) close(s->can_fd);
    s->can_fd = -1;
    if (s->cfd >= 0) close(s->cfd);
    if (s->lfd >= 0) close(s->lfd);
    s->cfd = s->lfd = -1;
}
