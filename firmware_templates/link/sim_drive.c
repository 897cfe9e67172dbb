/*
 * sim_drive.c - the simulated target: the generated composed drive (annfw_drive.c and its
 * blocks) behind the annfw link layer, built for the host (hil/drive_target.py builds it).
 *
 * PIL: each PIL_STEP is one drive event, exactly the record of the verify drive runner
 * (firmware_templates/runners/drive_runner.c.j2), 8 int32 words = 32 bytes:
 *   u8 type (0 fast step, 1 control step), u8 app (bit0 set reference, bit1 arm value,
 *   bit2 set arm, bit3 brake value, bit4 set brake, bit5 watchdog feed), u16 counter,
 *   u16 index capture, u8 hal (bit0 index valid, bit1 current valid, bit2 absolute angle
 *   valid), u8 0, u32 faults, i32 current mA, i16 absolute angle, i16 0, i32 reference,
 *   u32 t_edge, u32 t_now.
 * The HAL functions return those inputs; the application calls happen before the step.
 * The index capture is the timer's latch, as on hardware and in the verify drive runner: a
 * record with bit0 (index valid) latches its capture (a later one overwrites an unread one),
 * annfw_hal_encoder_index (the control step) returns it once and clears it.  So a pulse at any
 * commutation step of a period reaches the 400 Hz control step.  MODE_SET clears the latch.
 * PIL_RESULT: 4 int32 words = the runner's 16-byte output record of that event.
 * MODE_SET(PIL) starts from annfw_drive_init.  PARAM_GET: 0 supervisor state, 1 fault bits,
 * 2 reference, 3 encoder flags (ENCODER_F_HOMED: an index pulse homed the angle), 4 index
 * pulses accepted, 5 index pulses rejected, 6 PIL steps executed since boot.
 *
 * Stream: MODE_SET(STREAM) starts from annfw_drive_init and arms; the process then runs the
 * drive's own 400 Hz loop in real time against a rack model in this process (the drive
 * check's RackPlant with nominal parameters, ANNFW_SIM_* in annfw_identity.h): per period
 * ANNFW_SIM_K_FAST commutation steps, each advancing the rack, then one control step, whose
 * counter and edge times are the rack's at that instant (as a real timer's).  An
 * index edge of the rack (ANNFW_SIM_IDX_AT) sets the index latch the control step reads.
 * SETPOINT word 0 is the steering reference (deg * 2^angle_frac); every valid host frame
 * feeds the drive's watchdog; TELEMETRY every period: tick, encoder steering angle, command
 * u, supervisor state, fault bits, true rack steering angle (deg * 2^angle_frac), reference.
 *
 * The link runs on stdin/stdout (a pty or pipes: hil/simtarget.py); its clock is real time.
 * `sim_drive can`: CAN frames instead, one "ID DLC HEX" line each way (hil/slcan_emu.py's
 * SubprocessBackend puts an slcan or socketcand adapter emulator in front).
 * annfw_identity.h (generated next to this file) holds the identity constants.
 *
 * Built with -DANNFW_PORT_MAIN the POSIX main is left out and a port's main uses
 * sim_drive_app() (the callbacks, their context initialised), sim_drive_service() (after
 * every port_link_service: the drive's watchdog fed by every valid host frame) and
 * sim_drive_period() (one 400 Hz period of stream mode); sim_drive_m4.c is the Cortex-M one.
 */
#ifndef ANNFW_PORT_MAIN
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <time.h>
#include <unistd.h>

#include "sim_xcp.h"
#endif
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "annfw_drive.h"
#include "annfw_hal.h"
#include "annfw_identity.h"
#include "annfw_link.h"
#include "annfw_xcp_drive.h"
#include "sim_drive.h"

#define SIM_PI 3.14159265358979323846

/* ---------------------------------------------------------------- HAL from the PIL record */

typedef struct {
    uint16_t counter, cap, abs_u;
    uint16_t latch;           /* the timer's index capture register ... */
    uint8_t latched;          /* ... and its flag: set by a record with an index, cleared when read */
    uint8_t hal;
    uint32_t faults, te, tn, cur_u;
    six_step_out_t out;
} sim_hal_t;

static sim_hal_t *hal_now(void)
{
    static sim_hal_t h; /* the HAL functions take no context: one simulated board per process */
    return &h;
}

static int16_t s16(uint16_t u) { return (int16_t)(u >= 0x8000u ? (int32_t)u - 0x10000 : (int32_t)u); }
static int32_t s32(uint32_t u) { return u <= 0x7FFFFFFFu ? (int32_t)u : -(int32_t)(~u) - 1; }

uint16_t annfw_hal_encoder_counter(void) { return hal_now()->counter; }
int annfw_hal_encoder_index(uint16_t *captured)
{
    sim_hal_t *h = hal_now();
    if (!h->latched) return 0;
    *captured = h->latch;
    h->latched = 0u;
    return 1;
}
void annfw_hal_encoder_times(uint32_t *t_edge, uint32_t *t_now)
{
    *t_edge = hal_now()->te;
    *t_now = hal_now()->tn;
}
uint32_t annfw_hal_faults(void) { return hal_now()->faults; }
void annfw_hal_set_phases(const six_step_out_t *out) { hal_now()->out = *out; }
int annfw_hal_current_ma(int32_t *milliamps)
{
    *milliamps = s32(hal_now()->cur_u);
    return (hal_now()->hal & 2u) != 0u;
}
int annfw_hal_absolute_angle(int16_t *steer_q)
{
    *steer_q = s16(hal_now()->abs_u);
    return (hal_now()->hal & 4u) != 0u;
}

/* ---------------------------------------------------------------- rack model (stream mode) */

typedef struct {
    double th, w, i;          /* motor angle (rad), speed (rad/s), phase current (A) */
    double e_off;             /* electrical angle at count 0 (deg) */
    int64_t cnt, c0;
    uint32_t t_ticks, t_edge;
} sim_rack_t;

static int64_t rack_count(const sim_rack_t *r)
{
    return (int64_t)floor(r->th / (2.0 * SIM_PI) * (double)ANNFW_SIM_CPR);
}

static uint16_t rack_counter(const sim_rack_t *r)
{
    int64_t c = (ANNFW_SIM_DIRN > 0 ? r->cnt : -r->cnt) + r->c0;
    int64_t m = c % (int64_t)ANNFW_SIM_MODULUS;
    return (uint16_t)(m < 0 ? m + ANNFW_SIM_MODULUS : m);
}

/* k_U(theta) of the ideal trapezoidal machine (codegen/checks/six_step.py backemf_shape). */
static double backemf(double deg)
{
    double t = fmod(deg + 180.0, 360.0);
    double a;
    if (t < 0.0) t += 360.0;
    t -= 180.0;
    a = fabs(t);
    if (a <= 30.0) return -t / 30.0;
    if (a <= 150.0) return t > 0.0 ? -1.0 : 1.0;
    return (t > 0.0 ? 1.0 : -1.0) * (a - 180.0) / 30.0;
}

static void rack_init(sim_rack_t *r)
{
    memset(r, 0, sizeof *r);
    r->e_off = 37.0;
    r->c0 = 1234;
    r->t_ticks = 1000u;
    r->t_edge = 1000u;
    r->cnt = rack_count(r);
}

static void rack_step(sim_rack_t *r, const six_step_out_t *out, double dt)
{
    const double J = ANNFW_SIM_J, r2 = 2.0 * ANNFW_SIM_R;
    double k[3], kd = 0.0, v, damp, w;
    int n_hi = 0, n_lo = 0, x;
    double th_e = r->th * ANNFW_SIM_POLES * 180.0 / SIM_PI + r->e_off;
    int64_t old = r->cnt;
    uint32_t ticks = (uint32_t)lround(dt * ANNFW_SIM_CAPTURE_HZ);
    for (x = 0; x < 3; x++) {
        unsigned ph = ((unsigned)out->states >> (2 * x)) & 3u;
        k[x] = backemf(th_e - 120.0 * x);
        if (ph == 1u) { n_hi++; kd += k[x]; }
        if (ph == 2u) { n_lo++; kd -= k[x]; }
    }
    if (!(n_hi == 1 && n_lo == 1)) kd = 0.0;
    kd *= ANNFW_SIM_KE;
    v = (double)out->duty / ANNFW_SIM_PERIOD * ANNFW_SIM_VBUS;
    damp = kd * kd / r2 + (n_lo == 3 ? (2.0 * ANNFW_SIM_KE) * (2.0 * ANNFW_SIM_KE) / (2.0 * r2) : 0.0);
    w = (r->w + dt / J * kd * v / r2) / (1.0 + dt / J * damp);
    w = (w > 0 ? 1.0 : (w < 0 ? -1.0 : 0.0)) * fmax(fabs(w) - ANNFW_SIM_TC * dt / J, 0.0);
    r->i = (n_hi == 1 && n_lo == 1) ? (v - kd * w) / r2 : 0.0;
    r->th += w * dt;
    if (r->th < ANNFW_SIM_STOP_LO || r->th > ANNFW_SIM_STOP_HI) {
        r->th = fmin(fmax(r->th, ANNFW_SIM_STOP_LO), ANNFW_SIM_STOP_HI);
        w = 0.0;
    }
    r->w = w;
    r->cnt = rack_count(r);
    r->t_ticks += ticks;
    if (r->cnt != old) r->t_edge = r->t_ticks - ticks / 3u;
}

static int64_t floordiv(int64_t a, int64_t b)
{
    int64_t q = a / b;
    return (a % b != 0 && ((a < 0) != (b < 0))) ? q - 1 : q;
}

/* An index edge between counts old and r->cnt (the index at count ANNFW_SIM_IDX_AT modulo the
 * counts per revolution, as ScalarRack): the timer latches the counter value at the edge. */
static void rack_index(const sim_rack_t *r, int64_t old, sim_hal_t *h)
{
#if ANNFW_SIM_INDEX
    const int64_t a = floordiv(old - ANNFW_SIM_IDX_AT, ANNFW_SIM_CPR);
    const int64_t b = floordiv(r->cnt - ANNFW_SIM_IDX_AT, ANNFW_SIM_CPR);
    if (a != b) {
        const int64_t bc = ANNFW_SIM_IDX_AT + (int64_t)ANNFW_SIM_CPR * (a > b ? a : b);
        const int64_t m = ((ANNFW_SIM_DIRN > 0 ? bc : -bc) + r->c0) % (int64_t)ANNFW_SIM_MODULUS;
        h->latch = (uint16_t)(m < 0 ? m + ANNFW_SIM_MODULUS : m);
        h->latched = 1u;
    }
#else
    (void)r;
    (void)old;
    (void)h;
#endif
}

static int32_t rack_steer_q(const sim_rack_t *r)
{
    double q = r->th / ANNFW_SIM_GEAR * 180.0 / SIM_PI * (double)(1L << ANNFW_SIM_ANGLE_FRAC);
    return (int32_t)lround(fmin(fmax(q, -32768.0), 32767.0));
}

/* ---------------------------------------------------------------- application seam */

typedef struct {
    annfw_drive_t drive;
    annfw_link_identity_t id;
    annfw_link_iofmt_t fmts[12];
    uint8_t mode;
    sim_rack_t rack;
    int32_t reference;
    uint32_t pil_steps;       /* PIL_STEP requests executed since boot (PARAM_GET 6) */
    /* XCP (sim_drive_attach_xcp, docs/xcp.md): event 0 after every control step, event 1 every
     * ANNFW_XCP_COMM_PRESCALER-th commutation step; timestamps: real time in stream mode, the
     * control step's simulated time (steps / loop rate) in PIL mode */
    annfw_xcp_t *xcp;
    uint32_t (*xcp_now)(void *ctx);
    uint32_t xcp_steps;
    uint16_t xcp_comm;
} sim_app_t;

/* the DAQ timestamp of this instant: real time (stream), simulated time (PIL) */
static uint32_t xcp_time(const sim_app_t *a)
{
    if (a->mode == ANNFW_MODE_STREAM && a->xcp_now != NULL) return a->xcp_now(NULL);
    return (uint32_t)((uint64_t)a->xcp_steps * 1000000u / (uint64_t)ANNFW_SIM_LOOP_HZ);
}

static uint32_t w32(int32_t v)
{
    return (uint32_t)v;
}

static const annfw_link_identity_t *app_identity(void *ctx)
{
    return &((sim_app_t *)ctx)->id;
}

static uint8_t app_set_mode(void *ctx, uint8_t mode)
{
    sim_app_t *a = (sim_app_t *)ctx;
    if (mode == ANNFW_MODE_PIL || mode == ANNFW_MODE_STREAM) {
        annfw_drive_init(&a->drive);
        hal_now()->latched = 0u;
    }
    if (mode == ANNFW_MODE_STREAM) {
        a->reference = 0;
        annfw_set_reference(&a->drive, 0);
        annfw_arm(&a->drive, 1);
    } else if (a->mode == ANNFW_MODE_STREAM) {
        annfw_arm(&a->drive, 0);
    }
    a->mode = mode;
    return ANNFW_OK;
}

/* One drive event: w = the 8-word PIL record, o = its 16-byte output record. */
static void run_event(sim_app_t *a, const uint32_t *w, uint8_t *o)
{
    annfw_drive_t *d = &a->drive;
    sim_hal_t *h = hal_now();
    uint8_t app;
    app = (uint8_t)((w[0] >> 8) & 0xFFu);
    h->counter = (uint16_t)(w[0] >> 16);
    h->cap = (uint16_t)(w[1] & 0xFFFFu);
    h->hal = (uint8_t)((w[1] >> 16) & 0xFFu);
    h->faults = w[2];
    h->cur_u = w[3];
    h->abs_u = (uint16_t)(w[4] & 0xFFFFu);
    h->te = w[6];
    h->tn = w[7];
    if (h->hal & 1u) {   /* the index edge of the fast period before this event: the timer latches it */
        h->latch = h->cap;
        h->latched = 1u;
    }
    if (app & 1u) annfw_set_reference(d, s32(w[5]));
    if (app & 4u) annfw_arm(d, (app & 2u) != 0u);
    if (app & 16u) annfw_brake(d, (app & 8u) != 0u);
    if (app & 32u) annfw_watchdog_feed(d);
    memset(o, 0, 16u);
    if ((w[0] & 0xFFu) == 0u) {
        uint32_t e;
        annfw_commutation_step(d);
        if (a->xcp != NULL) annfw_xcp_comm_step(a->xcp, &a->xcp_comm, xcp_time(a));
        o[0] = (uint8_t)(h->out.cmp[0] & 0xFFu); o[1] = (uint8_t)(h->out.cmp[0] >> 8);
        o[2] = (uint8_t)(h->out.cmp[1] & 0xFFu); o[3] = (uint8_t)(h->out.cmp[1] >> 8);
        o[4] = (uint8_t)(h->out.cmp[2] & 0xFFu); o[5] = (uint8_t)(h->out.cmp[2] >> 8);
        o[6] = (uint8_t)(h->out.duty & 0xFFu); o[7] = (uint8_t)(h->out.duty >> 8);
        o[8] = h->out.states;
        o[9] = h->out.pins;
        o[10] = h->out.sector;
        o[11] = h->out.flags;
        e = ((uint32_t)d->elec_fast + d->corr) % (uint32_t)ANNFW_ID_CPR;
        o[12] = (uint8_t)(e & 0xFFu); o[13] = (uint8_t)(e >> 8);
        o[14] = (uint8_t)(d->cmd_age & 0xFFu); o[15] = (uint8_t)(d->cmd_age >> 8);
    } else {
        uint32_t c, pos;
        uint16_t st, cl;
        annfw_control_step(d);
        if (a->xcp != NULL) {
            a->xcp_steps++;
            annfw_xcp_event(a->xcp, ANNFW_XCP_EVENT_CONTROL, xcp_time(a));   /* same context, right after */
        }
        c = d->cmd;
        pos = (uint32_t)encoder_position(&d->enc);
        st = (uint16_t)encoder_steer_angle(&d->enc);
        cl = (uint16_t)d->cl;
        o[0] = (uint8_t)(c & 0xFFu); o[1] = (uint8_t)((c >> 8) & 0xFFu);
        o[2] = (uint8_t)((c >> 16) & 0xFFu); o[3] = (uint8_t)(c >> 24);
        o[4] = d->state;
        o[5] = d->fault;
        o[6] = (uint8_t)(d->corr & 0xFFu); o[7] = (uint8_t)(d->corr >> 8);
        o[8] = (uint8_t)(pos & 0xFFu); o[9] = (uint8_t)((pos >> 8) & 0xFFu);
        o[10] = (uint8_t)((pos >> 16) & 0xFFu); o[11] = (uint8_t)(pos >> 24);
        o[12] = (uint8_t)(st & 0xFFu); o[13] = (uint8_t)(st >> 8);
        o[14] = (uint8_t)(cl & 0xFFu); o[15] = (uint8_t)(cl >> 8);
    }
}

static void put_record(const uint8_t *o, int32_t *out)
{
    uint8_t i;
    for (i = 0; i < 4u; i++) {
        uint32_t v = (uint32_t)o[4u * i] | ((uint32_t)o[4u * i + 1u] << 8) |
                     ((uint32_t)o[4u * i + 2u] << 16) | ((uint32_t)o[4u * i + 3u] << 24);
        out[i] = s32(v);
    }
}

/*
 * PIL_STEP with 8 words: one event (the record above), 4 words out.
 * PIL_STEP with 8 + 4k words (k = 1..4; needs ANNFW_LINK_MAX_IO >= 8 + 4k): one control
 * period, k commutation steps then the control step, 4k + 5 words out (the k fast output
 * records, the control record, then the encoder speed estimate after the control step,
 * int32 rpm * 2^ENCODER_SPEED_FRAC).  Words 0..7 are the control event's record (above) with
 * type 2 and, in the pad byte (word 1 bits 24..31), bit j = index valid at fast step j: its
 * counter, t_edge and t_now are the HAL's at the control instant, after the fast steps (the
 * control step reads the counter and the edge times itself, together: its speed sample);
 * then per fast step j: counter | index capture << 16, faults, t_edge, t_now.  Each fast
 * step sees the control record's HAL flags with bit 0 from the mask; the application calls
 * happen after the fast steps, before the control step, as with single events.  An index
 * valid bit means an index edge in the fast period just before that event (bit j: before
 * fast step j, word 1 bit 16 with the capture in word 1 bits 0..15: after the last fast
 * step); it sets the latch, which the control step reads and clears.
 */
static uint8_t app_pil_step(void *ctx, uint32_t step, const int32_t *in, uint8_t n_in, int32_t *out,
                            uint8_t *n_out)
{
    sim_app_t *a = (sim_app_t *)ctx;
    uint32_t w[8];
    uint8_t o[16];
    uint8_t i;
    (void)step;
    a->pil_steps++;
    if (n_in == 8u) {
        for (i = 0; i < 8u; i++) {
            w[i] = w32(in[i]);
        }
        run_event(a, w, o);
        put_record(o, out);
        *n_out = 4;
        return ANNFW_OK;
    }
    if (n_in >= 12u && n_in <= 24u && (n_in - 8u) % 4u == 0u && n_in <= ANNFW_LINK_MAX_IO &&
        (w32(in[0]) & 0xFFu) == 2u) {
        const uint8_t k = (uint8_t)((n_in - 8u) / 4u);
        const uint32_t w1 = w32(in[1]);
        uint8_t j;
        if (4u * k + 5u > ANNFW_LINK_MAX_IO) {
            return ANNFW_ERR_BAD_LENGTH;
        }
        for (j = 0; j < k; j++) {
            const int32_t *f = in + 8u + 4u * j;
            w[0] = w32(f[0]) << 16;                       /* type 0, no application calls */
            w[1] = (w32(f[0]) >> 16) | (((w1 >> 16) & 0xFEu) << 16) |
                   ((uint32_t)((w1 >> (24u + j)) & 1u) << 16);
            w[2] = w32(f[1]);
            w[3] = w32(in[3]);
            w[4] = w32(in[4]);
            w[5] = 0u;
            w[6] = w32(f[2]);
            w[7] = w32(f[3]);
            run_event(a, w, o);
            put_record(o, out + 4u * j);
        }
        for (i = 0; i < 8u; i++) {
            w[i] = w32(in[i]);
        }
        w[0] = (w[0] & ~0xFFu) | 1u;
        w[1] &= 0x00FFFFFFu;
        run_event(a, w, o);
        put_record(o, out + 4u * k);
        out[4u * k + 4u] = encoder_speed(&a->drive.enc);
        *n_out = (uint8_t)(4u * k + 5u);
        return ANNFW_OK;
    }
    return ANNFW_ERR_BAD_LENGTH;
}

static uint8_t app_setpoint(void *ctx, const int32_t *v, uint8_t n)
{
    sim_app_t *a = (sim_app_t *)ctx;
    if (n < 1u) {
        return ANNFW_ERR_BAD_LENGTH;
    }
    a->reference = v[0];
    annfw_set_reference(&a->drive, v[0]);
    return ANNFW_OK;
}

/* One 400 Hz period of stream mode: the fast steps with the rack, then the control step. */
static void stream_period(sim_app_t *a, annfw_link_t *l, uint32_t tick)
{
    sim_hal_t *h = hal_now();
    annfw_drive_t *d = &a->drive;
    const double dt = 1.0 / ANNFW_SIM_LOOP_HZ / ANNFW_SIM_K_FAST;
    int32_t v[7];
    int j;
    h->faults = 0;
    h->hal = 2u | 4u;
    for (j = 0; j < ANNFW_SIM_K_FAST; j++) {
        const int64_t old = a->rack.cnt;
        h->counter = rack_counter(&a->rack);
        h->te = a->rack.t_edge;
        h->tn = a->rack.t_ticks;
        annfw_commutation_step(d);
        if (a->xcp != NULL) annfw_xcp_comm_step(a->xcp, &a->xcp_comm, xcp_time(a));
        rack_step(&a->rack, &h->out, dt);
        rack_index(&a->rack, old, h);
    }
    /* the control step reads the counter and the edge times itself: the rack's now, after the fast steps */
    h->counter = rack_counter(&a->rack);
    h->te = a->rack.t_edge;
    h->tn = a->rack.t_ticks;
    h->cur_u = (uint32_t)lround(fabs(a->rack.i) * 1000.0);
    h->abs_u = (uint16_t)(rack_steer_q(&a->rack) & 0xFFFF);
    annfw_control_step(d);
    if (a->xcp != NULL) {
        a->xcp_steps++;
        annfw_xcp_event(a->xcp, ANNFW_XCP_EVENT_CONTROL, xcp_time(a));   /* same context, right after */
    }
    v[0] = (int32_t)encoder_steer_angle(&d->enc);
    v[1] = (int32_t)(int16_t)(d->cmd & 0xFFFFu);
    v[2] = (int32_t)annfw_drive_state(d);
    v[3] = (int32_t)annfw_drive_fault(d);
    v[4] = rack_steer_q(&a->rack);
    v[5] = a->reference;
    (void)annfw_link_send_telemetry(l, tick, v, 6);
}

static uint8_t app_param_get(void *ctx, uint8_t id, int32_t *value)
{
    sim_app_t *a = (sim_app_t *)ctx;
    switch (id) {
    case 0: *value = (int32_t)annfw_drive_state(&a->drive); return ANNFW_OK;
    case 1: *value = (int32_t)annfw_drive_fault(&a->drive); return ANNFW_OK;
    case 2: *value = (int32_t)a->drive.reference; return ANNFW_OK;
    /* the encoder block's index bookkeeping (read-only): flags (ENCODER_F_HOMED ...), pulses
     * accepted, pulses rejected */
    case 3: *value = (int32_t)a->drive.enc.flags; return ANNFW_OK;
    case 4: *value = (int32_t)a->drive.enc.index_good; return ANNFW_OK;
    case 5: *value = (int32_t)a->drive.enc.index_bad; return ANNFW_OK;
    /* PIL_STEP requests executed since boot: a retried step answered from the link's cache
     * does not count (tests/hil/test_link_recovery.py) */
    case 6: *value = (int32_t)(a->pil_steps & 0x7FFFFFFFu); return ANNFW_OK;
    default: return ANNFW_ERR_BAD_PARAM;
    }
}

static uint8_t app_param_set(void *ctx, uint8_t id, int32_t value, int32_t *applied)
{
    sim_app_t *a = (sim_app_t *)ctx;
    if (id == 2u) {
        annfw_set_reference(&a->drive, value);
        *applied = value;
        return ANNFW_OK;
    }
    *applied = 0;
    return ANNFW_ERR_BAD_PARAM;
}

static uint16_t app_faults(void *ctx)
{
    return (uint16_t)annfw_drive_fault(&((sim_app_t *)ctx)->drive);
}

static void app_watchdog(void *ctx)
{
    annfw_watchdog_expire(&((sim_app_t *)ctx)->drive);
}

/* ---------------------------------------------------------------- the application for a port's main */

static sim_app_t *app_now(void)
{
    static sim_app_t a;
    return &a;
}

const annfw_link_app_t *sim_drive_app(void)
{
    static const uint8_t model_sha[32] = ANNFW_ID_MODEL_SHA256;
    static const uint8_t board_sha[32] = ANNFW_ID_BOARD_SHA256;
    static annfw_link_app_t cb;
    sim_app_t *a = app_now();
    uint8_t i;
    memset(a, 0, sizeof *a);
    annfw_drive_init(&a->drive);
    rack_init(&a->rack);
    for (i = 0; i < 12u; i++) {
        a->fmts[i] = ANNFW_IOFMT(0, 2, 0); /* 8 PIL record words in, 4 output record words out */
    }
    a->id.fw_version = ANNFW_ID_FW_VERSION;
    a->id.model_sha256 = model_sha;
    a->id.board_sha256 = board_sha;
    a->id.n_inputs = 8;
    a->id.n_outputs = 4;
    a->id.formats = a->fmts;
    cb.identity = app_identity;
    cb.set_mode = app_set_mode;
    cb.pil_step = app_pil_step;
    cb.setpoint = app_setpoint;
    cb.param_get = app_param_get;
    cb.param_set = app_param_set;
    cb.faults = app_faults;
    cb.watchdog_expired = app_watchdog;
    cb.ctx = a;
    return &cb;
}

void sim_drive_attach_xcp(annfw_xcp_t *x, uint32_t (*now_us)(void *ctx))
{
    sim_app_t *a = app_now();
    a->xcp = x;
    a->xcp_now = now_us;
    a->xcp_steps = 0;
    a->xcp_comm = 0;
}

annfw_drive_t *sim_drive_drive(void)
{
    return &app_now()->drive;
}

void sim_drive_service(const annfw_link_t *l)
{
    static uint32_t seen;
    if (l->cnt.rx_frames != seen) {
        seen = l->cnt.rx_frames;
        annfw_watchdog_feed(&app_now()->drive); /* every valid host frame feeds the drive */
    }
}

void sim_drive_period(annfw_link_t *l, uint32_t tick)
{
    if (annfw_link_mode(l) == ANNFW_MODE_STREAM) {
        stream_period(app_now(), l, tick);
    }
}

#ifndef ANNFW_PORT_MAIN
/* ---------------------------------------------------------------- host main (stdio link) */

static void hal_uart_write(void *ctx, const uint8_t *data, uint16_t len)
{
    size_t n = len;
    (void)ctx;
    while (n > 0u) {
        ssize_t w = write(1, data, n);
        if (w < 0) {
            if (errno == EINTR) continue;
            return;
        }
        data += (size_t)w;
        n -= (size_t)w;
    }
}

static int hal_can_send(void *ctx, uint16_t id, const uint8_t *data, uint8_t dlc)
{
    static const char hex[] = "0123456789ABCDEF";
    char line[32];
    size_t n = 0;
    uint8_t i;
    (void)ctx;
    line[n++] = hex[(id >> 8) & 0xFu];
    line[n++] = hex[(id >> 4) & 0xFu];
    line[n++] = hex[id & 0xFu];
    line[n++] = ' ';
    line[n++] = (char)('0' + (dlc > 8u ? 8u : dlc));
    line[n++] = ' ';
    for (i = 0; i < dlc && i < 8u; i++) {
        line[n++] = hex[data[i] >> 4];
        line[n++] = hex[data[i] & 0xFu];
    }
    line[n++] = '\n';
    hal_uart_write(NULL, (const uint8_t *)line, (uint16_t)n);
    return 0;
}

/* One "ID DLC HEX" line: an 11-bit frame to the link, a 29-bit one to XCP on CAN (when served on
 * this line stream: xs != NULL); malformed lines are dropped. */
static void can_line(annfw_link_t *l, const char *s, size_t n, sim_xcp_t *xs, annfw_xcp_t *x)
{
    uint32_t id;
    uint8_t ext, d[8], dlc;
    if (sim_xcp_parse_line(s, n, &id, &ext, d, &dlc) != 0) return;
    if (ext) {
        if (xs != NULL) sim_xcp_can_frame(xs, x, id, ext, d, dlc);
        return;
    }
    annfw_link_rx_can(l, id, 0, d, dlc);
}

static uint64_t now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static uint32_t xcp_now_us(void *ctx)
{
    (void)ctx;
    return (uint32_t)now_us();
}

static uint64_t now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000u + (uint64_t)ts.tv_nsec / 1000000u;
}

/* sim_drive [can] [--xcp tcp:HOST:PORT|udp:HOST:PORT|can|can:FD] ("can": with `can` only) */
int main(int argc, char **argv)
{
    int can = 0;
    const char *xcp_spec = NULL;
    static sim_xcp_t xs;
    static annfw_xcp_t xcp;
    struct pollfd pf[4];
    int i;
    static char line[64];
    size_t line_len = 0;
    static annfw_link_t link;
    annfw_link_hal_t hal = {hal_uart_write, hal_can_send, NULL};
    uint8_t buf[512];
    uint64_t last;
    uint64_t next_period;
    uint32_t tick = 0;
    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "can") == 0) {
            can = 1;
        } else if (strcmp(argv[i], "--xcp") == 0 && i + 1 < argc) {
            xcp_spec = argv[++i];
        } else {
            fprintf(stderr, "sim_drive: unknown argument '%s' (usage: sim_drive [can] "
                    "[--xcp tcp:HOST:PORT|udp:HOST:PORT|can|can:FD])\n", argv[i]);
            return 2;
        }
    }
    annfw_link_init(&link, &hal, sim_drive_app(), 0, can ? ANNFW_PORT_CAN : ANNFW_PORT_UART);
    if (xcp_spec != NULL) {
        if (sim_xcp_open(&xs, xcp_spec) != 0) return 2;
        if (xs.can == 1 && !can) {
            fprintf(stderr, "sim_drive: --xcp can shares the link's CAN lines: give 'can' too, or --xcp can:FD\n");
            return 2;
        }
        if (annfw_xcp_drive_init(&xcp, sim_drive_drive(), sim_xcp_max_cto(&xs), sim_xcp_max_dto(&xs), xcp_now_us,
                                 NULL) != 0) {
            fprintf(stderr, "sim_drive: the XCP slave refused its configuration\n");
            return 2;
        }
        sim_drive_attach_xcp(&xcp, xcp_now_us);
    }
    annfw_link_announce(&link);
    last = now_ms();
    next_period = now_us();
    for (;;) {
        uint64_t t;
        int nfd = 1;
        pf[0].fd = 0;
        pf[0].events = POLLIN;
        pf[0].revents = 0;
        if (xcp_spec != NULL) nfd += sim_xcp_pollfds(&xs, pf + 1, 3);
        if (poll(pf, (nfds_t)nfd, 1) > 0 && (pf[0].revents & (POLLIN | POLLHUP | POLLERR))) {
            ssize_t n = read(0, buf, sizeof buf);
            if (n <= 0) {
                if (n < 0 && errno == EINTR) continue;
                return 0;
            }
            if (!can) {
                annfw_link_rx_bytes(&link, buf, (size_t)n);
            } else {
                ssize_t j;
                for (j = 0; j < n; j++) {
                    char c = (char)buf[j];
                    if (c == '\n') {
                        can_line(&link, line, line_len, xcp_spec != NULL && xs.can == 1 ? &xs : NULL, &xcp);
                        line_len = 0;
                    } else if (line_len < sizeof line) {
                        line[line_len++] = c;
                    }
                }
            }
        }
        sim_drive_service(&link);
        if (xcp_spec != NULL) sim_xcp_service(&xs, &xcp);
        t = now_ms();
        if (t != last) {
            annfw_link_tick(&link, (uint32_t)(t - last));
            last = t;
        }
        if (now_us() >= next_period) {
            next_period += (uint64_t)(1000000.0 / ANNFW_SIM_LOOP_HZ);
            if (now_us() > next_period + 50000u) {
                next_period = now_us(); /* stalled (e.g. stopped): resynchronise */
            }
            tick++;
            sim_drive_period(&link, tick);
        }
    }
}
#endif /* ANNFW_PORT_MAIN */
