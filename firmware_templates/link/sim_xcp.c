/*
 * sim_xcp.c - XCP on TCP/UDP for the simulated host target (sim_xcp.h, docs/xcp.md).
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
    annfw_xcp_eth_init(&s->eth);
    if (strncmp(spec, "tcp:", 4) == 0) {
        s->udp = 0;
    } else if (strncmp(spec, "udp:", 4) == 0) {
        s->udp = 1;
    } else {
        fprintf(stderr, "sim_drive: --xcp: expected tcp:HOST:PORT or udp:HOST:PORT, got '%s'\n", spec);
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
    if (s->cfd >= 0) close(s->cfd);
    if (s->lfd >= 0) close(s->lfd);
    s->cfd = s->lfd = -1;
}
