/* amr_fw.c: the board firmware core (docs/protocol.md; see amr_fw.h for the API).
 *
 * Sections of docs/protocol.md: 4 receiver (rx_*), 5 replies to damaged frames (damage_*),
 * 6 LM629 requests (chip_request), 7 board commands (dispatch), 8 watchdog (watchdog_*).
 * firmware_sim/firmware.py is the same design in Python; the two must answer alike byte for
 * byte (tests/test_firmware_diff.py).
 */
#include "amr_fw.h"

#include <string.h>

#include "amr_lm629.h"

#define TARGET_MASK 0x0Fu
#define LPES_TRIPPED (AMR_LM_POSITION_ERROR | AMR_LM_MOTOR_OFF)
#define CYCLE_VELOCITY_MAX 0x3FFFFFFFL
#define LTRJ_CYCLE_FORWARD (AMR_LM_TRJ_FORWARD | AMR_LM_TRJ_VELOCITY_MODE | AMR_LM_TRJ_VELOCITY_LOADED)
#define LTRJ_CYCLE_REVERSE (AMR_LM_TRJ_VELOCITY_MODE | AMR_LM_TRJ_VELOCITY_LOADED)
#define LTRJ_STOP_SMOOTHLY (AMR_LM_TRJ_STOP_SMOOTHLY | AMR_LM_TRJ_VELOCITY_MODE) /* 0x0C00 */
#define LTRJ_MOTOR_OFF (AMR_LM_TRJ_MOTOR_OFF | AMR_LM_TRJ_VELOCITY_MODE)         /* 0x0900 */

enum board_op {
    OP_PING = 0x01,
    OP_SET_WATCHDOG = 0x02,
    OP_READ_ENCODERS = 0x03,
    OP_CYCLE = 0x04,
    OP_BOARD_STATUS = 0x05,
    OP_BOARD_RESET = 0x06,
    OP_SIM_TRUTH = 0x07,
    OP_CLEAR_FLAGS = 0x08
};

/* ---- bytes ---------------------------------------------------------------------------------- */

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)v;
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] << 24 | (uint32_t)p[1] << 16 | (uint32_t)p[2] << 8 | p[3];
}

static int32_t get_i32(const uint8_t *p)
{
    uint32_t u = get_u32(p);
    /* two's complement without relying on implementation-defined conversion */
    return (u & 0x80000000UL) ? (int32_t)(-(int32_t)(~u) - 1) : (int32_t)u;
}

/* ---- sending -------------------------------------------------------------------------------- */

static void send_frame(amr_fw *fw, const amr_frame *frame)
{
    const amr_hal *hal = fw->hal;
    uint8_t header[4];
    uint16_t crc;
    uint8_t i;
    header[0] = frame->len;
    header[1] = frame->seq;
    header[2] = frame->addr;
    header[3] = frame->op;
    crc = amr_crc16(header, 4, 0xFFFFu);
    crc = amr_crc16(frame->payload, frame->len, crc);
    hal->link_putc(hal->ctx, AMR_SYNC);
    for (i = 0; i < 4u; i++) {
        hal->link_putc(hal->ctx, header[i]);
    }
    for (i = 0; i < frame->len; i++) {
        hal->link_putc(hal->ctx, frame->payload[i]);
    }
    hal->link_putc(hal->ctx, (uint8_t)(crc >> 8));
    hal->link_putc(hal->ctx, (uint8_t)crc);
}

/* Reply header for `request`: SEQ and OP echoed, ADDR bit 7 set, RESULT first (section 5). */
static void reply_start(const amr_frame *request, amr_frame *reply, uint8_t result)
{
    reply->seq = request->seq;
    reply->addr = (uint8_t)(request->addr | AMR_REPLY_BIT);
    reply->op = request->op;
    reply->len = 1;
    reply->payload[0] = result;
}

static void reply_error(amr_fw *fw, const amr_frame *request, amr_frame *reply, uint8_t result)
{
    reply_start(request, reply, result);
    fw->stats.error_replies++;
}

static void reply_chip_error(amr_fw *fw, const amr_frame *request, amr_frame *reply,
                             uint8_t result, uint8_t status)
{
    reply_error(fw, request, reply, result);
    reply->payload[1] = status;
    reply->len = 2;
}

/* ---- board state ---------------------------------------------------------------------------- */

static void power_on(amr_fw *fw)
{
    fw->flags = (uint8_t)(AMR_FLAG_RESET | (fw->config.simulator ? AMR_FLAG_SIMULATOR : 0u));
    fw->watchdog_ms = fw->config.watchdog_ms;
    fw->watchdog_armed = 0;
    fw->watchdog_state = AMR_WATCHDOG_IDLE;
    fw->last_request_us = 0;
    fw->stop_started_us = 0;
    fw->next_poll_us = 0;
    memset(&fw->stats, 0, sizeof fw->stats);
}

void amr_fw_init(amr_fw *fw, const amr_hal *hal, const amr_fw_config *config)
{
    memset(fw, 0, sizeof *fw);
    fw->hal = hal;
    fw->config = *config;
    power_on(fw);
}

/* ---- LM629 reads (section 7: READ_ENCODERS and CYCLE) ---------------------------------------- */

/* RDRP of both chips, then both status bytes (after busy clears), then the reply. */
static void encoders_reply(amr_fw *fw, const amr_frame *request, amr_frame *reply)
{
    const amr_hal *hal = fw->hal;
    uint8_t position[2][4];
    uint8_t status[2];
    uint8_t axis;
    uint8_t result;
    for (axis = 0; axis < 2u; axis++) {
        result = amr_lm_command(hal, axis, AMR_LM_RDRP, 0, 0, position[axis], 4, &status[axis]);
        if (result != AMR_RESULT_OK) {
            reply_chip_error(fw, request, reply, result, status[axis]);
            return;
        }
    }
    for (axis = 0; axis < 2u; axis++) {
        if (!amr_lm_wait_ready(hal, axis, &status[axis])) {
            reply_chip_error(fw, request, reply, AMR_RESULT_BUSY_TIMEOUT, status[axis]);
            return;
        }
    }
    reply_start(request, reply, AMR_RESULT_OK);
    put_u32(&reply->payload[1], fw->now_us);
    memcpy(&reply->payload[5], position[0], 4);
    memcpy(&reply->payload[9], position[1], 4);
    reply->payload[13] = status[0];
    reply->payload[14] = status[1];
    reply->payload[15] = fw->flags;
    reply->len = 16;
}

/* LTRJ + STT with a control word and an optional 32-bit value (watchdog, CYCLE). */
static uint8_t trajectory(amr_fw *fw, uint8_t axis, uint16_t control, const uint32_t *value,
                          uint8_t *status)
{
    uint8_t data[6];
    uint8_t result;
    put_u16(data, control);
    if (value) {
        put_u32(&data[2], *value);
    }
    result = amr_lm_command(fw->hal, axis, AMR_LM_LTRJ, data, value ? 6u : 2u, 0, 0, status);
    if (result != AMR_RESULT_OK) {
        return result;
    }
    return amr_lm_command(fw->hal, axis, AMR_LM_STT, 0, 0, 0, 0, status);
}

/* CYCLE (section 7): per axis LTRJ velocity mode + STT, an LPES-tripped axis left alone; both
 * axes are commanded even if the first fails; then READ_ENCODERS. */
static void cycle(amr_fw *fw, const amr_frame *request, amr_frame *reply)
{
    uint8_t error = AMR_RESULT_OK;
    uint8_t error_status = 0;
    uint8_t axis;
    for (axis = 0; axis < 2u; axis++) {
        int32_t word = get_i32(&request->payload[4u * axis]);
        uint32_t magnitude = word < 0 ? (uint32_t)(-word) : (uint32_t)word;
        uint8_t status;
        uint8_t result;
        if (!amr_lm_wait_ready(fw->hal, axis, &status)) {
            result = AMR_RESULT_BUSY_TIMEOUT;
        } else if ((status & LPES_TRIPPED) == LPES_TRIPPED) {
            continue; /* an STT would turn the motor back on and hide the trip */
        } else {
            result = trajectory(fw, axis, word >= 0 ? LTRJ_CYCLE_FORWARD : LTRJ_CYCLE_REVERSE,
                                &magnitude, &status);
        }
        if (result != AMR_RESULT_OK && error == AMR_RESULT_OK) {
            error = result;
            error_status = status;
        }
    }
    if (error != AMR_RESULT_OK) {
        reply_chip_error(fw, request, reply, error, error_status);
        return;
    }
    encoders_reply(fw, request, reply);
}

/* ---- requests ------------------------------------------------------------------------------- */

static void chip_request(amr_fw *fw, const amr_frame *request, amr_frame *reply)
{
    uint8_t axis = (uint8_t)((request->addr & TARGET_MASK) - 1u);
    uint8_t data[AMR_MAX_PAYLOAD];
    uint8_t status;
    uint8_t result;
    int n_read;
    if (request->op == AMR_LM_RDSTAT) {
        if (!amr_lm_wait_ready(fw->hal, axis, &status)) {
            reply_chip_error(fw, request, reply, AMR_RESULT_BUSY_TIMEOUT, status);
            return;
        }
        reply_start(request, reply, AMR_RESULT_OK);
        reply->payload[1] = status;
        reply->len = 2;
        return;
    }
    n_read = amr_lm_read_length(request->op);
    result = amr_lm_command(fw->hal, axis, request->op, request->payload, request->len, data,
                            (uint8_t)n_read, &status);
    if (result != AMR_RESULT_OK) {
        reply_chip_error(fw, request, reply, result, status);
        return;
    }
    reply_start(request, reply, AMR_RESULT_OK);
    memcpy(&reply->payload[1], data, (size_t)n_read);
    reply->len = (uint8_t)(1 + n_read);
}

/* The watchdog's stop sequence ends when the host takes control back (section 8). */
static void host_takes_control(amr_fw *fw)
{
    fw->watchdog_state = AMR_WATCHDOG_IDLE;
}

/* Only the host that drives restarts the watchdog (section 8): an executed CYCLE, LTRJ, STT or
 * RESET to a chip, and SET_WATCHDOG (the explicit keep-alive); reads and polls do not. */
static void feed_watchdog(amr_fw *fw)
{
    fw->last_request_us = fw->now_us;
    fw->watchdog_armed = 1;
}

/* Board command (ADDR 0). Returns 1 when the board must reset after the reply. */
static int board_request(amr_fw *fw, const amr_frame *request, amr_frame *reply)
{
    static const uint8_t request_len[9] = {0xFF, 0, 2, 0, 8, 0, 0, 0, 1}; /* by OP, section 7 */
    uint8_t op = request->op;
    if (op < OP_PING || op > OP_CLEAR_FLAGS || (op == OP_SIM_TRUTH && !fw->config.sim_truth)) {
        reply_error(fw, request, reply, AMR_RESULT_UNKNOWN);
        return 0;
    }
    if (request->len != request_len[op]) {
        reply_error(fw, request, reply, AMR_RESULT_BAD_LENGTH);
        return 0;
    }
    switch (op) {
    case OP_PING:
        reply_start(request, reply, AMR_RESULT_OK);
        reply->payload[1] = AMR_PROTOCOL_VERSION;
        reply->payload[2] = AMR_FW_MAJOR;
        reply->payload[3] = AMR_FW_MINOR;
        reply->payload[4] = fw->config.simulator ? 0x01u : 0x00u;
        reply->len = 5;
        return 0;
    case OP_SET_WATCHDOG:
        fw->watchdog_ms = (uint16_t)((uint16_t)request->payload[0] << 8 | request->payload[1]);
        feed_watchdog(fw);
        reply_start(request, reply, AMR_RESULT_OK);
        return 0;
    case OP_READ_ENCODERS:
        encoders_reply(fw, request, reply);
        return 0;
    case OP_CYCLE: {
        int32_t v0 = get_i32(&request->payload[0]);
        int32_t v1 = get_i32(&request->payload[4]);
        if (v0 > CYCLE_VELOCITY_MAX || v0 < -CYCLE_VELOCITY_MAX || v1 > CYCLE_VELOCITY_MAX ||
            v1 < -CYCLE_VELOCITY_MAX) {
            reply_error(fw, request, reply, AMR_RESULT_BAD_VALUE); /* nothing commanded */
            return 0;
        }
        feed_watchdog(fw);
        host_takes_control(fw);
        cycle(fw, request, reply);
        return 0;
    }
    case OP_BOARD_STATUS:
        reply_start(request, reply, AMR_RESULT_OK);
        reply->payload[1] = fw->flags;
        put_u16(&reply->payload[2], fw->watchdog_ms);
        put_u32(&reply->payload[4], fw->stats.frames_received);
        put_u32(&reply->payload[8], fw->stats.crc_errors);
        reply->len = 12;
        return 0;
    case OP_BOARD_RESET:
        reply_start(request, reply, AMR_RESULT_OK);
        return 1;
    case OP_SIM_TRUTH: {
        amr_sim_pose pose;
        fw->config.sim_truth(fw->config.sim_ctx, &pose);
        reply_start(request, reply, AMR_RESULT_OK);
        put_u32(&reply->payload[1], (uint32_t)pose.x_um);
        put_u32(&reply->payload[5], (uint32_t)pose.y_um);
        put_u32(&reply->payload[9], (uint32_t)pose.theta_urad);
        put_u32(&reply->payload[13], fw->now_us);
        reply->len = 17;
        return 0;
    }
    default: /* OP_CLEAR_FLAGS; the simulator bit stays */
        fw->flags = (uint8_t)(fw->flags & (uint8_t)~request->payload[0]);
        if (fw->config.simulator) {
            fw->flags |= AMR_FLAG_SIMULATOR;
        }
        reply_start(request, reply, AMR_RESULT_OK);
        reply->payload[1] = fw->flags;
        reply->len = 2;
        return 0;
    }
}

/* A good frame (section 5): returns 1 with *reply filled for a request, 0 for a reply (ignored);
 * *reset is set when BOARD_RESET must follow the reply. */
static int dispatch(amr_fw *fw, const amr_frame *request, amr_frame *reply, int *reset)
{
    uint8_t target = request->addr & TARGET_MASK;
    *reset = 0;
    if (request->addr & AMR_REPLY_BIT) {
        fw->stats.ignored_frames++;
        return 0;
    }
    fw->stats.frames_received++;
    if (request->addr & 0x70u || target > 2u) {
        reply_error(fw, request, reply, AMR_RESULT_UNKNOWN);
        return 1;
    }
    if (target == 0u) {
        *reset = board_request(fw, request, reply);
        return 1;
    }
    {
        int expected = amr_lm_write_length(request->op, request->payload, request->len);
        if (expected < 0) {
            reply_error(fw, request, reply, AMR_RESULT_UNKNOWN);
            return 1;
        }
        if (request->len != (uint8_t)expected) {
            reply_error(fw, request, reply, AMR_RESULT_BAD_LENGTH);
            return 1;
        }
    }
    if (request->op == AMR_LM_STT || request->op == AMR_LM_RESET || request->op == AMR_LM_LTRJ) {
        feed_watchdog(fw);
    }
    if (request->op == AMR_LM_STT || request->op == AMR_LM_RESET) {
        host_takes_control(fw);
    }
    chip_request(fw, request, reply);
    return 1;
}

/* BOARD_RESET after its reply: RESET to both chips, the board back to power-on (section 7). */
static void board_reset(amr_fw *fw)
{
    uint8_t axis;
    uint8_t status;
    for (axis = 0; axis < 2u; axis++) {
        (void)amr_lm_command(fw->hal, axis, AMR_LM_RESET, 0, 0, 0, 0, &status);
    }
    power_on(fw);
}

int amr_fw_handle_frame(amr_fw *fw, const amr_frame *request, amr_frame *reply)
{
    int reset;
    int has_reply;
    fw->now_us = fw->hal->micros(fw->hal->ctx);
    has_reply = dispatch(fw, request, reply, &reset);
    if (reset) {
        board_reset(fw);
    }
    return has_reply;
}

void amr_fw_ignore_frame(amr_fw *fw)
{
    fw->stats.ignored_frames++;
}

/* ---- receiver (section 4) and damaged frames (section 5) --------------------------------------
 *
 * The algorithm of amr_hil_drivers.framing.FrameDecoder, one byte at a time: the buffer holds a
 * partial frame that starts with SYNC; an oversized LEN or a CRC mismatch drops the SYNC byte
 * only and scans again, so a frame that starts inside a damaged one is still found. Each held byte keeps
 * its arrival time and each candidate is timed from its own SYNC: a partial frame whose SYNC
 * arrived more than the frame timeout ago loses that SYNC, and so does every candidate behind it
 * that is as old. A scan runs when a byte arrives and when a partial frame times out; only the
 * first damage one scan finds is reported (the rest lies in bytes of a frame already judged),
 * and a scan after a timeout answers none (its bytes belong to a frame given up on; a CRC
 * mismatch is still counted).
 */

static void rx_drop(amr_fw *fw, uint8_t n)
{
    fw->rx_len = (uint8_t)(fw->rx_len - n);
    memmove(fw->rx, fw->rx + n, fw->rx_len);
    memmove(fw->rx_us, fw->rx_us + n, fw->rx_len * sizeof fw->rx_us[0]);
}

/* 0x01 / 0x02 to a damaged frame's header, if its ADDR names a target (section 5). */
static void damage_reply(amr_fw *fw, uint8_t seq, uint8_t addr, uint8_t op, uint8_t result)
{
    amr_frame *reply = &fw->reply;
    if (addr > 2u) {
        return;
    }
    reply->seq = seq;
    reply->addr = (uint8_t)(addr | AMR_REPLY_BIT);
    reply->op = op;
    reply->len = 1;
    reply->payload[0] = result;
    fw->stats.error_replies++;
    send_frame(fw, reply);
}

static void damage_crc(amr_fw *fw)
{
    if (fw->scan_reported) {
        return;
    }
    fw->scan_reported = 1;
    fw->stats.crc_errors++;
    if (fw->scan_answers) {
        damage_reply(fw, fw->rx[2], fw->rx[3], fw->rx[4], AMR_RESULT_BAD_CRC);
    }
}

static void bad_length_remove(amr_fw *fw, uint8_t i)
{
    fw->bad_len_n--;
    memmove(&fw->bad_len[i], &fw->bad_len[i + 1u], (fw->bad_len_n - i) * sizeof fw->bad_len[0]);
}

/* One more header byte for oversized LEN i; 1 when its header is complete and answered 0x02. */
static int bad_length_collect(amr_fw *fw, uint8_t i, uint8_t byte)
{
    fw->bad_len[i].header[fw->bad_len[i].count++] = byte;
    if (fw->bad_len[i].count < 3u) {
        return 0;
    }
    damage_reply(fw, fw->bad_len[i].header[0], fw->bad_len[i].header[1], fw->bad_len[i].header[2],
                 AMR_RESULT_BAD_LENGTH);
    return 1;
}

/* An oversized LEN: answered 0x02 with the three bytes after LEN as SEQ ADDR OP, if they come
 * within the frame timeout of its SYNC (those already held now, the rest as they arrive). Each
 * is answered on its own; at most three wait at a time, as a waiting one's LEN is one of the last
 * three bytes received. */
static void damage_oversized(amr_fw *fw)
{
    uint8_t i;
    uint8_t n = fw->bad_len_n;
    if (fw->scan_reported) {
        return;
    }
    fw->scan_reported = 1;
    if (!fw->scan_answers || n == AMR_BAD_LEN_MAX) {
        return;
    }
    fw->bad_len[n].count = 0;
    fw->bad_len[n].since_us = fw->rx_us[0];
    fw->bad_len_n++;
    for (i = 2; i < fw->rx_len && i < 5u; i++) {
        if (bad_length_collect(fw, n, fw->rx[i])) {
            bad_length_remove(fw, n);
            return;
        }
    }
}

/* A received byte completes the headers of earlier oversized LENs; one whose header did not
 * come within the frame timeout of its SYNC is given up (like a timed-out frame). */
static void bad_length_byte(amr_fw *fw, uint8_t byte)
{
    uint8_t i = 0;
    while (i < fw->bad_len_n) {
        if ((uint32_t)(fw->now_us - fw->bad_len[i].since_us) > AMR_FRAME_TIMEOUT_US ||
            bad_length_collect(fw, i, byte)) {
            bad_length_remove(fw, i);
        } else {
            i++;
        }
    }
}

static void rx_frame(amr_fw *fw)
{
    amr_frame *request = &fw->request;
    int reset;
    request->len = fw->rx[1];
    request->seq = fw->rx[2];
    request->addr = fw->rx[3];
    request->op = fw->rx[4];
    memcpy(request->payload, &fw->rx[AMR_HEADER_SIZE], request->len);
    rx_drop(fw, (uint8_t)(AMR_OVERHEAD + request->len));
    if (dispatch(fw, request, &fw->reply, &reset)) {
        send_frame(fw, &fw->reply);
    }
    if (reset) {
        board_reset(fw);
    }
}

static void rx_scan(amr_fw *fw, uint8_t answers)
{
    fw->scan_reported = 0;
    fw->scan_answers = answers;
    while (fw->rx_len) {
        uint8_t sync = 0;
        uint8_t len;
        uint8_t total;
        uint16_t crc;
        while (sync < fw->rx_len && fw->rx[sync] != AMR_SYNC) {
            sync++;
        }
        if (sync == fw->rx_len) {
            fw->rx_len = 0; /* garbage */
            break;
        }
        if (sync) {
            rx_drop(fw, sync);
        }
        if (fw->rx_len < 2u) {
            break;
        }
        len = fw->rx[1];
        if (len > AMR_MAX_PAYLOAD) {
            damage_oversized(fw);
            rx_drop(fw, 1);
            continue;
        }
        total = (uint8_t)(AMR_OVERHEAD + len);
        if (fw->rx_len < total) {
            break;
        }
        crc = amr_crc16(&fw->rx[1], (uint16_t)(4u + len), 0xFFFFu);
        if (crc != (uint16_t)((uint16_t)fw->rx[5u + len] << 8 | fw->rx[6u + len])) {
            damage_crc(fw);
            rx_drop(fw, 1);
            continue;
        }
        rx_frame(fw);
    }
}

static void rx_byte(amr_fw *fw, uint8_t byte)
{
    if (fw->bad_len_n) {
        bad_length_byte(fw, byte);
    }
    fw->rx_us[fw->rx_len] = fw->now_us;
    fw->rx[fw->rx_len++] = byte;
    rx_scan(fw, 1);
}

/* Section 4 step 3: each partial frame whose SYNC is older than the frame timeout loses it. */
static void rx_expire(amr_fw *fw)
{
    while (fw->rx_len && (uint32_t)(fw->now_us - fw->rx_us[0]) > AMR_FRAME_TIMEOUT_US) {
        rx_drop(fw, 1);
        rx_scan(fw, 0);
    }
}

/* ---- watchdog (section 8) ------------------------------------------------------------------- */

static void watchdog_trip(amr_fw *fw)
{
    uint8_t axis;
    uint8_t status;
    fw->flags |= AMR_FLAG_WATCHDOG_EXPIRED;
    fw->stats.watchdog_trips++;
    fw->watchdog_state = AMR_WATCHDOG_STOPPING;
    fw->stop_started_us = fw->now_us;
    fw->next_poll_us = fw->now_us + AMR_STOP_POLL_US;
    for (axis = 0; axis < 2u; axis++) {
        if (amr_lm_wait_ready(fw->hal, axis, &status) && !(status & AMR_LM_MOTOR_OFF)) {
            (void)trajectory(fw, axis, LTRJ_STOP_SMOOTHLY, 0, &status);
        }
    }
}

static void watchdog_poll_stop(amr_fw *fw)
{
    uint8_t axis;
    uint8_t status;
    int stopped = 1;
    for (axis = 0; axis < 2u; axis++) {
        uint8_t velocity[4];
        if (amr_lm_command(fw->hal, axis, AMR_LM_RDDV, 0, 0, velocity, 4, &status) !=
                AMR_RESULT_OK ||
            get_u32(velocity) != 0u) {
            stopped = 0;
        }
    }
    if (!stopped && (uint32_t)(fw->now_us - fw->stop_started_us) < AMR_STOP_TIMEOUT_US) {
        fw->next_poll_us = fw->now_us + AMR_STOP_POLL_US;
        return;
    }
    for (axis = 0; axis < 2u; axis++) {
        (void)trajectory(fw, axis, LTRJ_MOTOR_OFF, 0, &status);
    }
    fw->watchdog_state = AMR_WATCHDOG_STOPPED;
}

static void watchdog_run(amr_fw *fw)
{
    if (fw->watchdog_state == AMR_WATCHDOG_IDLE && fw->watchdog_armed && fw->watchdog_ms &&
        (uint32_t)(fw->now_us - fw->last_request_us) >= (uint32_t)fw->watchdog_ms * 1000UL) {
        watchdog_trip(fw);
    }
    if (fw->watchdog_state == AMR_WATCHDOG_STOPPING &&
        (int32_t)(fw->now_us - fw->next_poll_us) >= 0) {
        watchdog_poll_stop(fw);
    }
}

/* ---- main loop ------------------------------------------------------------------------------ */

void amr_fw_poll(amr_fw *fw)
{
    const amr_hal *hal = fw->hal;
    int c;
    fw->now_us = hal->micros(hal->ctx);
    rx_expire(fw);
    while ((c = hal->link_getc(hal->ctx)) >= 0) {
        rx_byte(fw, (uint8_t)c);
    }
    watchdog_run(fw);
}

int amr_fw_next_event(const amr_fw *fw, int32_t *due_in_us)
{
    if (fw->watchdog_state == AMR_WATCHDOG_STOPPING) {
        *due_in_us = (int32_t)(fw->next_poll_us - fw->now_us);
        return 1;
    }
    if (fw->watchdog_state == AMR_WATCHDOG_IDLE && fw->watchdog_armed && fw->watchdog_ms) {
        *due_in_us =
            (int32_t)(fw->last_request_us + (uint32_t)fw->watchdog_ms * 1000UL - fw->now_us);
        return 1;
    }
    return 0;
}

uint8_t amr_fw_flags(const amr_fw *fw)
{
    return fw->flags;
}

uint16_t amr_fw_watchdog_ms(const amr_fw *fw)
{
    return fw->watchdog_ms;
}

uint8_t amr_fw_watchdog_state(const amr_fw *fw)
{
    return fw->watchdog_state;
}

uint8_t amr_fw_pending(const amr_fw *fw)
{
    return fw->rx_len;
}

void amr_fw_get_stats(const amr_fw *fw, amr_fw_stats *out)
{
    *out = fw->stats;
}

size_t amr_fw_size(void)
{
    return sizeof(amr_fw);
}
