/*
 * sim_xcp.h - XCP on TCP, UDP or CAN for the simulated host target (sim_drive.c): POSIX sockets,
 * non-blocking, polled in the target's loop next to the annfw link (docs/xcp.md).
 *
 *   sim_xcp_t s;
 *   if (sim_xcp_open(&s, "tcp:127.0.0.1:5555") != 0) ...   (or "udp:HOST:PORT", "can", "can:FD")
 *   n = sim_xcp_pollfds(&s, fds, 3);   fds to wait on (POLLIN), beside the link's
 *   sim_xcp_service(&s, &x);           accept, receive, send every packet the slave has
 *
 * XCP on CAN: no transport header, one packet per frame (DLC = its length; a master's padding to
 * DLC 8 is ignored by the slave), CMD on the 29-bit id ANNFW_XCP_CAN_ID_CMD, everything the slave
 * sends on ANNFW_XCP_CAN_ID_RES (annfw_xcp_cfg.h, from the board's [xcp]).  The frames are lines
 * "IIIIIIII DLC HEX" (8 hex digits: a 29-bit id; 3: an 11-bit one), as hil/slcan_emu.py's
 * SubprocessBackend speaks them.  "can": on the link's own CAN line stream (`sim_drive can`,
 * stdin/stdout: one controller, the link's 11-bit frames and XCP's 29-bit ones on one bus; the
 * port's line parser hands the 29-bit frames to sim_xcp_can_frame); "can:FD": on file descriptor FD
 * (a socket the harness passed, when the link runs over the UART).
 */
#ifndef ANNFW_SIM_XCP_H
#define ANNFW_SIM_XCP_H

#include <poll.h>
#include <stdint.h>

#include "annfw_xcp.h"
#include "annfw_xcp_tl.h"

#define SIM_XCP_TX_CAP (4u + 512u)

#define SIM_XCP_CAN_LINE 32u  /* "IIIIIIII 8 " + 16 hex digits + newline = 28 */

typedef struct {
    int udp;                    /* 0 TCP, 1 UDP */
    int can;                    /* 0 ETH; 1 CAN on the link's stdio line stream; 2 CAN on can_fd; 3 its fd closed */
    int can_fd;                 /* CAN: the fd the lines are read from (-1: the port's) and written to */
    char can_rx[SIM_XCP_CAN_LINE * 2u];   /* can:FD: the line being received */
    unsigned can_rx_len;
    uint32_t can_rx_frames, can_rx_bad;   /* frames taken (CMD id), lines dropped (malformed) */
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

/* spec "tcp:HOST:PORT" or "udp:HOST:PORT" (HOST an IPv4 address or localhost), "can" or "can:FD".
 * 0, or -1 with a message on stderr. */
int sim_xcp_open(sim_xcp_t *s, const char *spec);
/* The MAX_CTO and MAX_DTO of the transport opened (ANNFW_XCP_ETH_* or ANNFW_XCP_CAN_*). */
uint8_t sim_xcp_max_cto(const sim_xcp_t *s);
uint16_t sim_xcp_max_dto(const sim_xcp_t *s);
/* One line "ID DLC HEX" (without its newline): 0 with *id, *ext (8 id digits: 29-bit), data and
 * *dlc set, -1 malformed. */
int sim_xcp_parse_line(const char *line, size_t n, uint32_t *id, uint8_t *ext, uint8_t *data, uint8_t *dlc);
/* A received CAN frame: a 29-bit frame on ANNFW_XCP_CAN_ID_CMD goes to the slave (others are not
 * XCP's and are ignored). */
void sim_xcp_can_frame(sim_xcp_t *s, annfw_xcp_t *x, uint32_t id, uint8_t ext, const uint8_t *data, uint8_t dlc);
/* The sockets to wait on (events POLLIN); returns how many were written (at most max). */
int sim_xcp_pollfds(const sim_xcp_t *s, struct pollfd *fds, int max);
/* One round: a new TCP connection replaces the old one (the session restarts), received bytes go to
 * the slave, then every packet it has is sent until the socket would block. */
void sim_xcp_service(sim_xcp_t *s, annfw_xcp_t *x);
void sim_xcp_close(sim_xcp_t *s);

#endif
