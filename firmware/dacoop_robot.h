/* The robot side of the dacoop serial protocol, version 1 (docs/protocol.md): framing, CRC,
 * the command state machine, the heading PID with its speed limits, the watchdog and
 * telemetry. It behaves as dacoop/robots/fake_robot.py, the Python reference robot.
 *
 * Portable C99: no heap, no OS calls, fixed buffers, float arithmetic. The caller
 *   1. passes every byte the serial line delivers to dr_feed();
 *   2. calls dr_tick() every few milliseconds (the reference steps 5 ms) with the measured
 *      heading and turn rate, and drives the wheels at wheel_left_mps and wheel_right_mps;
 *   3. after each dr_feed() and dr_tick(), sends what dr_take_telemetry() writes.
 *
 * Units are SI (m, s, rad, m/s, rad/s, V). Angles are in the world frame of the tracking
 * system, counter-clockwise from +x; turn rates are positive counter-clockwise.
 */
#ifndef DACOOP_ROBOT_H
#define DACOOP_ROBOT_H

#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DR_PROTOCOL_VERSION 1
#define DR_BROADCAST_ID 255          /* host to robot: addresses every robot */
#define DR_MAX_FRAME_BYTES 64        /* longest COBS-encoded frame buffered; longer is noise */
#define DR_WATCHDOG_S 0.3f           /* s without a HeadingCommand before a moving robot stops */
#define DR_TELEMETRY_PERIOD_S 0.05f  /* s between unasked Telemetry frames (20 Hz) */
#define DR_TELEMETRY_FRAME_BYTES 19  /* one Telemetry frame on the wire, delimiters included */

/* Message types (the payload's type byte). */
enum {
    DR_HEADING_COMMAND = 0x01,
    DR_STOP = 0x02,
    DR_ESTOP = 0x03,
    DR_CLEAR_ESTOP = 0x04,
    DR_HEARTBEAT = 0x05,
    DR_TELEMETRY = 0x81
};

/* The robot state reported in Telemetry. */
typedef enum {
    DR_IDLE = 0,      /* start-up or e-stop cleared, no command since: wheels still */
    DR_MOVING = 1,    /* tracking the latest HeadingCommand */
    DR_STOPPED = 2,   /* a Stop arrived: still until a newer HeadingCommand */
    DR_ESTOPPED = 3,  /* an EStop arrived: still, commands ignored until ClearEStop */
    DR_WATCHDOG = 4   /* no HeadingCommand for DR_WATCHDOG_S: still until the next one */
} dr_state;

/* The drive and its controller; dr_init() sets the reference values, which a robot with
 * other wheels may change before its first dr_tick(). */
typedef struct {
    float wheel_base_m;          /* distance between the wheels' contact points (0.16) */
    float max_wheel_speed_mps;   /* cap on each wheel's speed (0.4) */
    float max_turn_rate_radps;   /* cap on the turn rate (4) */
    float kp;                    /* turn rate per heading error, rad/s per rad (6) */
    float ki;                    /* turn rate per error integral, rad/s per rad s (1) */
    float kd;                    /* turn rate per measured turn rate, rad/s per rad/s (0.1) */
    float integral_limit_rad_s;  /* bound on the error integral, rad s (0.5) */
} dr_params;

/* What the frame decoder has seen; every bad frame lands in exactly one counter. */
typedef struct {
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t bad_length;    /* payload too short, broken COBS, or wrong body length */
    uint32_t unknown_type;
    uint32_t bad_version;
    uint32_t bad_value;     /* a field out of range (an unknown robot state) */
    uint32_t oversize;      /* runs of more than DR_MAX_FRAME_BYTES without a zero byte */
} dr_stats;

typedef struct {
    /* Set by dr_init(); params and battery_v may be changed by the caller. */
    uint8_t id;                  /* this robot's protocol id, 0..254 */
    dr_params params;
    float battery_v;             /* battery voltage, V, reported in Telemetry */

    /* Read by the caller. */
    dr_state state;
    float target_heading_rad;    /* heading reference the PID tracks (the last command's) */
    float target_speed_mps;      /* forward speed the last command asked for */
    float speed_mps;             /* forward speed applied now */
    float turn_rate_radps;       /* turn rate applied now */
    float wheel_left_mps;        /* wheel speeds that realise both, forward positive */
    float wheel_right_mps;
    uint16_t last_seq;           /* sequence number of the last host frame accepted (0 before) */
    dr_stats stats;

    /* The core's own. */
    float integral_rad_s;        /* heading error integral, rad s */
    float since_accept_s;        /* age of the last accepted frame, saturating at the watchdog */
    float since_command_s;       /* age of the last HeadingCommand, likewise */
    float until_telemetry_s;     /* time to the next unasked Telemetry */
    uint16_t telemetry_seq;      /* this robot's own frame counter */
    uint8_t telemetry_owed;      /* Telemetry frames due but not yet taken */
    uint8_t rx[DR_MAX_FRAME_BYTES];
    uint8_t rx_len;
    bool rx_overflowed;          /* dropping a too long run up to the next zero byte */
} dr_robot;

/* Start idle, with the heading reference at the robot's present heading (rad). */
void dr_init(dr_robot *r, uint8_t id, float heading_rad);

/* One received byte. Returns the message type of the frame this byte completed when the
 * robot accepted it (a DR_* message type), 0 otherwise. */
uint8_t dr_feed(dr_robot *r, uint8_t byte);

/* Advance dt_s seconds: watchdog, heading PID, speed limits, telemetry schedule. heading_rad
 * is the measured heading (any range), turn_rate_radps the measured turn rate (the PID's
 * derivative term). Updates speed_mps, turn_rate_radps and the wheel speeds. */
void dr_tick(dr_robot *r, float dt_s, float heading_rad, float turn_rate_radps);

/* Writes one due Telemetry frame into out and returns its length (DR_TELEMETRY_FRAME_BYTES),
 * or returns 0 when none is due. Call until it returns 0. */
uint8_t dr_take_telemetry(dr_robot *r, uint8_t out[DR_TELEMETRY_FRAME_BYTES]);

#ifdef __cplusplus
}
#endif

#endif
