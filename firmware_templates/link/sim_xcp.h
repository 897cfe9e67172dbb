/*
 * sim_xcp.h - XCP on TCP or UDP for the simulated host target (sim_drive.c): POSIX sockets,
 * non-blocking, polled in the target's loop next to the annfw link (docs/xcp.md).
 *
 *   sim_xcp_t s;
 *   if (sim_xcp_open(&s, "tcp:127.0.0.1:5555") != 0) ...   (or "udp:HOST:PORT")
 *   n = sim_xcp_pollfds(&s, fds, 3);   fds to wait on (POLLIN), beside the link's
 *   sim_xcp_service(&s, &x);           accept, receive, send every packet the slave has
 */
#ifndef ANNFW_SIM_XCP_H
#define ANNFW_SIM_XCP_H

#include <poll.h>
#include <stdint.h>

#include "annfw_xcp.h"
#include "annfw_xcp_tl.h"

#define SIM_XCP_TX_CAP (4u + 512u)

typedef struct {
    int udp;                    /* 0 TCP, 1 UDP */
    int lfd;                    /* TCP: the listening socket; UDP: the socket */
    int cfd;                    /* TCP: the master's connection (-1: none) */
    int have_peer;              /* UDP: a master has sent a datagram */
    unsigned char peer[128];    /* UDP: its address (struct sockaddr_storage) */
    unsigned peer_len;
    annfw_xcp_eth_t eth;
    uint8_t tx[SIM_XCP_TX_CAP]; /* the message being sent (TCP: may go out in parts) */
    uint16_t tx_len, tx_off;
    uint32_t connections, tx_msgs, tx_dropped;
} sim_xcp_t;

/* spec "tcp:HOST:PORT" or "udp:HOST:PORT" (HOST an IPv4 address or localhost).  0, or -1 with a
 * message on stderr. */
int sim_xcp_open(sim_xcp_t *s, const char *spec);
/* The sockets to wait on (events POLLIN); returns how many were written (at most max). */
int sim_xcp_pollfds(const sim_xcp_t *s, struct pollfd *fds, int max);
/* One round: a new TCP connection replaces the old one (the session restarts), received bytes go to
 * the slave, then every packet it has is sent until the socket would block. */
void sim_xcp_service(sim_xcp_t *s, annfw_xcp_t *x);
void sim_xcp_close(sim_xcp_t *s);

#endif
