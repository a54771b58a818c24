/* amr_fw.h: the board firmware core, the board side of docs/protocol.md (C99, no heap, no globals).
 *
 * All state lives in one amr_fw that the port allocates (statically on a microcontroller). A
 * port's main loop is
 *
 *     static amr_fw fw;
 *     amr_fw_init(&fw, &hal, &config);
 *     for (;;) amr_fw_poll(&fw);
 *
 * amr_fw_poll() reads the clock once (that time stamps every byte and frame of the poll), drops a
 * partial frame older than the frame timeout, drains link_getc() until it returns -1, answers
 * every frame found through link_putc(), then runs the watchdog. Chip requests, CYCLE and the
 * watchdog's stop sequence drive the LM629s through amr_lm629.h inside the poll.
 *
 * A transport that delivers whole frames (CAN after reassembly, docs/protocol.md section 10)
 * calls amr_fw_handle_frame() instead of feeding bytes; the reply comes back as a frame.
 *
 * Flash: a port can place the CRC table in program memory by defining AMR_FLASH (e.g. PROGMEM)
 * and AMR_FLASH_READ_U16(address) (e.g. pgm_read_word) before the core is compiled, e.g. with
 * -include avr/pgmspace.h -DAMR_FLASH=PROGMEM -DAMR_FLASH_READ_U16=pgm_read_word.
 */
#ifndef AMR_FW_H
#define AMR_FW_H

#include <stddef.h>
#include <stdint.h>

#include "amr_hal.h"

#define AMR_PROTOCOL_VERSION 1
#define AMR_FW_MAJOR 1
#define AMR_FW_MINOR 0

#define AMR_SYNC 0xA5u
#define AMR_MAX_PAYLOAD 64u
#define AMR_HEADER_SIZE 5u /* SYNC LEN SEQ ADDR OP */
#define AMR_OVERHEAD 7u    /* header + CRC */
#define AMR_MAX_FRAME (AMR_OVERHEAD + AMR_MAX_PAYLOAD)
#define AMR_REPLY_BIT 0x80u

#define AMR_FRAME_TIMEOUT_US 20000UL    /* docs/protocol.md section 4, step 3 */
#define AMR_BAD_LEN_MAX 4u             /* oversized-LEN headers collected at a time */
#define AMR_STOP_POLL_US 1000UL         /* watchdog stop sequence: RDDV poll period (section 8) */
#define AMR_STOP_TIMEOUT_US 2000000UL   /* motor off at the latest this long after expiry */

/* RESULT codes (docs/protocol.md section 5). */
#define AMR_RESULT_OK 0x00u
#define AMR_RESULT_BAD_CRC 0x01u
#define AMR_RESULT_BAD_LENGTH 0x02u
#define AMR_RESULT_UNKNOWN 0x03u
#define AMR_RESULT_CHIP_ERROR 0x04u
#define AMR_RESULT_BUSY_TIMEOUT 0x05u
#define AMR_RESULT_BAD_VALUE 0x06u

/* Board flags (section 7). */
#define AMR_FLAG_WATCHDOG_EXPIRED 0x01u
#define AMR_FLAG_RESET 0x02u
#define AMR_FLAG_SIMULATOR 0x04u

/* Watchdog state (section 8). */
#define AMR_WATCHDOG_IDLE 0u     /* not armed, off, or armed and not expired */
#define AMR_WATCHDOG_STOPPING 1u /* expired: decelerating, motors off once stopped */
#define AMR_WATCHDOG_STOPPED 2u  /* expired: motors off */

/* One frame without SYNC, LEN and CRC: what travels, whatever the medium. */
typedef struct amr_frame {
    uint8_t seq;
    uint8_t addr;
    uint8_t op;
    uint8_t len; /* PAYLOAD bytes, 0..64 */
    uint8_t payload[AMR_MAX_PAYLOAD];
} amr_frame;

/* Ground truth for SIM_TRUTH (simulator only), REP-103 world frame. */
typedef struct amr_sim_pose {
    int32_t x_um;
    int32_t y_um;
    int32_t theta_urad;
} amr_sim_pose;

typedef struct amr_fw_config {
    uint16_t watchdog_ms; /* power-on watchdog period [ms], 0 = off (board.watchdog_s) */
    uint8_t simulator;    /* nonzero in an emulator: PING flag bit 0, board flag bit 2 */
    /* SIM_TRUTH source; NULL (a real board): SIM_TRUTH is answered 0x03. */
    void (*sim_truth)(void *sim_ctx, amr_sim_pose *pose);
    void *sim_ctx;
} amr_fw_config;

/* Counters since power-on or BOARD_RESET, wrapping at 2^32. */
typedef struct amr_fw_stats {
    uint32_t frames_received; /* good requests (BOARD_STATUS) */
    uint32_t crc_errors;      /* frames dropped for a CRC mismatch, counted (BOARD_STATUS) */
    uint32_t error_replies;   /* replies with a RESULT other than 0x00 */
    uint32_t ignored_frames;  /* good frames with the reply bit */
    uint32_t watchdog_trips;
} amr_fw_stats;

/* The whole firmware state. Fields are the core's; ports read them only through the functions
 * below. */
typedef struct amr_fw {
    const amr_hal *hal;
    amr_fw_config config;
    uint32_t now_us; /* time of the current poll (or frame, for amr_fw_handle_frame) */

    /* receiver (docs/protocol.md section 4): a partial frame starting with SYNC */
    uint8_t rx[AMR_MAX_FRAME];
    uint32_t rx_us[AMR_MAX_FRAME]; /* when each held byte arrived: each candidate is timed from
                                      its own SYNC (amr_hil_drivers.framing.FrameDecoder rules) */
    uint8_t rx_len;
    uint8_t scan_reported; /* the current scan has reported its one damaged frame */
    uint8_t scan_answers;  /* the current scan answers damage (not after a frame timeout) */
    /* oversized LENs whose three header bytes (SEQ ADDR OP) are being collected, each answered on
       its own (section 5) */
    struct {
        uint8_t header[3];
        uint8_t count;
        uint32_t since_us; /* its SYNC's arrival */
    } bad_len[AMR_BAD_LEN_MAX];
    uint8_t bad_len_n;

    /* board state (section 7, 8) */
    uint8_t flags;
    uint16_t watchdog_ms;
    uint8_t watchdog_armed; /* a motion command has arrived since power-on / BOARD_RESET */
    uint8_t watchdog_state;
    uint32_t last_request_us;
    uint32_t stop_started_us;
    uint32_t next_poll_us;
    amr_fw_stats stats;

    amr_frame request; /* scratch: the frame being handled */
    amr_frame reply;   /* scratch: its reply */
} amr_fw;

/* Power-on state: flags "reset" (+ "simulator"), watchdog at config->watchdog_ms and not running
 * until the first good request, counters 0. Does not touch the chips (they power up reset). */
void amr_fw_init(amr_fw *fw, const amr_hal *hal, const amr_fw_config *config);

/* One pass of the main loop (see the top of this file). */
void amr_fw_poll(amr_fw *fw);

/* Handle one whole frame that arrived at micros() now (e.g. reassembled from CAN). Returns 1 and
 * fills *reply when the frame calls for one, 0 for a frame with the reply bit (ignored). */
int amr_fw_handle_frame(amr_fw *fw, const amr_frame *request, amr_frame *reply);

/* Count a frame the transport received that is not for this board (e.g. a CAN identifier outside
 * the mapping of docs/protocol.md section 10) in the ignored frames. */
void amr_fw_ignore_frame(amr_fw *fw);

/* When the next poll has watchdog work (expiry or a stop-sequence poll): returns 1 and the time
 * from the last poll's clock reading to then in *due_in_us (negative: overdue); 0 if none. */
int amr_fw_next_event(const amr_fw *fw, int32_t *due_in_us);

uint8_t amr_fw_flags(const amr_fw *fw);
uint16_t amr_fw_watchdog_ms(const amr_fw *fw);
uint8_t amr_fw_watchdog_state(const amr_fw *fw);
uint8_t amr_fw_pending(const amr_fw *fw); /* bytes of an unfinished frame held */
void amr_fw_get_stats(const amr_fw *fw, amr_fw_stats *out);

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection; check "123456789" = 0x29B1),
 * continued from crc (start with 0xFFFF). */
uint16_t amr_crc16(const uint8_t *data, uint16_t n, uint16_t crc);

/* sizeof(amr_fw), for bindings that allocate it. */
size_t amr_fw_size(void);

#endif /* AMR_FW_H */
