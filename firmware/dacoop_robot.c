/* The robot side of the dacoop serial protocol: see dacoop_robot.h and docs/protocol.md. */
#include "dacoop_robot.h"

#include <math.h>

#define PI_F 3.14159265358979f
#define ANGLE_UNITS_PER_RAD (32768.0f / PI_F)  /* angles travel as int16 "binary angles" */
#define SPEED_UNITS_PER_MPS 1000.0f            /* speeds travel in mm/s */
#define VOLTAGE_UNITS_PER_V 1000.0f            /* voltages travel in mV */
#define HEADER_BYTES 5                         /* version, type, robot id, sequence u16 */
#define CRC_BYTES 2
#define TELEMETRY_PAYLOAD_BYTES (HEADER_BYTES + 9 + CRC_BYTES)

/* --- numbers ------------------------------------------------------------------------------ */

static float min_f(float a, float b) { return a < b ? a : b; }

static float max_f(float a, float b) { return a > b ? a : b; }

static float clamp_f(float x, float low, float high) { return x < low ? low : (x > high ? high : x); }

/* Into [-pi, pi), up to float rounding. */
static float wrap_angle(float a) { return a - 2.0f * PI_F * floorf((a + PI_F) / (2.0f * PI_F)); }

/* To the nearest integer; x must fit an int32. */
static int32_t round_i32(float x) { return (int32_t)(x < 0.0f ? x - 0.5f : x + 0.5f); }

static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

static void put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)(v & 0xFF);
    p[1] = (uint8_t)(v >> 8);
}

static float angle_from_units(uint16_t units) {
    int32_t signed_units = units < 0x8000u ? (int32_t)units : (int32_t)units - 65536;
    return (float)signed_units / ANGLE_UNITS_PER_RAD;
}

/* Any angle is sent wrapped; the cast to u16 wraps +pi's 32768 to -32768 as the host does. */
static uint16_t angle_to_units(float angle_rad) {
    return (uint16_t)round_i32(wrap_angle(angle_rad) * ANGLE_UNITS_PER_RAD);
}

/* Firmware cannot refuse to report, so a value beyond the field's range is sent clamped. */
static uint16_t fixed_to_units(float value, float units_per_si, int32_t low, int32_t high) {
    return (uint16_t)round_i32(clamp_f(value * units_per_si, (float)low, (float)high));
}

/* --- CRC, COBS, sequence numbers ---------------------------------------------------------- */

/* CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no final xor. */
static uint16_t crc16(const uint8_t *p, uint8_t n) {
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (int i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

/* Payloads here are far shorter than 254 bytes, so every code byte is a run length + 1 and
 * none is the 0xFF of a 254-byte run. Returns the encoded length, n + 1. */
static uint8_t cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out) {
    uint8_t code_at = 0, len = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = (uint8_t)(len - code_at);
            code_at = len++;
        } else {
            out[len++] = in[i];
        }
    }
    out[code_at] = (uint8_t)(len - code_at);
    return len;
}

/* Decodes buf[0..n), which holds no zero byte, in place (the payload never overtakes the
 * input it is read from). Returns the payload length, or -1 when a code byte points past the
 * end; that includes 0xFF, whose 254-byte run cannot fit DR_MAX_FRAME_BYTES. */
static int cobs_decode(uint8_t *buf, uint8_t n) {
    int in = 0, out = 0;
    while (in < n) {
        int code = buf[in];
        if (in + code > n)
            return -1;
        for (int k = 1; k < code; k++)
            buf[out++] = buf[in + k];
        in += code;
        if (in < n)
            buf[out++] = 0;
    }
    return out;
}

/* seq comes after `than` in the wrapping u16 sequence: up to 32767 steps ahead. */
static bool seq_newer(uint16_t seq, uint16_t than) {
    uint16_t ahead = (uint16_t)(seq - than);
    return ahead != 0 && ahead < 0x8000u;
}

/* --- state machine ------------------------------------------------------------------------ */

void dr_init(dr_robot *r, uint8_t id, float heading_rad) {
    const dr_robot start = {
        .id = id,
        .params = {
            .wheel_base_m = 0.16f,
            .max_wheel_speed_mps = 0.4f,
            .max_turn_rate_radps = 4.0f,
            .kp = 6.0f,
            .ki = 1.0f,
            .kd = 0.1f,
            .integral_limit_rad_s = 0.5f,
        },
        .state = DR_IDLE,
        .target_heading_rad = wrap_angle(heading_rad),
        /* As if the last frame were old: the first frame is accepted whatever its number. */
        .since_accept_s = DR_WATCHDOG_S,
        .since_command_s = DR_WATCHDOG_S,
    };
    *r = start;
}

static void drive(dr_robot *r, float speed_mps, float turn_rate_radps) {
    float wheel_offset = 0.5f * turn_rate_radps * r->params.wheel_base_m;
    r->speed_mps = speed_mps;
    r->turn_rate_radps = turn_rate_radps;
    r->wheel_left_mps = speed_mps - wheel_offset;
    r->wheel_right_mps = speed_mps + wheel_offset;
}

static void halt(dr_robot *r, dr_state state) {
    r->state = state;
    r->integral_rad_s = 0.0f;
    drive(r, 0.0f, 0.0f);
}

static void owe_telemetry(dr_robot *r) {
    if (r->telemetry_owed < UINT8_MAX)
        r->telemetry_owed++;
}

static void apply(dr_robot *r, uint8_t type, const uint8_t *body) {
    if (type == DR_ESTOP) {
        halt(r, DR_ESTOPPED);
    } else if (r->state == DR_ESTOPPED) {
        if (type == DR_CLEAR_ESTOP)
            r->state = DR_IDLE;
    } else if (type == DR_STOP) {
        halt(r, DR_STOPPED);
    } else if (type == DR_HEADING_COMMAND) {
        r->target_heading_rad = angle_from_units(get_u16(body));
        r->target_speed_mps = (float)get_u16(body + 2) / SPEED_UNITS_PER_MPS;
        r->since_command_s = 0.0f;
        r->state = DR_MOVING;
    }
}

/* Applies a valid frame if it is for this robot and passes the sequence rule. */
static bool accept(dr_robot *r, uint8_t type, uint8_t robot_id, uint16_t seq, const uint8_t *body) {
    if ((robot_id != r->id && robot_id != DR_BROADCAST_ID) || type == DR_TELEMETRY)
        return false;
    /* After a watchdog period without an accepted frame the last number is forgotten, so a
     * restarted host, counting from 0 again, is heard. */
    bool fresh = seq_newer(seq, r->last_seq) || r->since_accept_s >= DR_WATCHDOG_S;
    /* A duplicate or late frame is ignored, but a late stop is safe and a lost one is not. */
    if (!fresh && type != DR_STOP && type != DR_ESTOP)
        return false;
    if (fresh) {
        r->last_seq = seq;
        r->since_accept_s = 0.0f;
    }
    apply(r, type, body);
    if (type == DR_HEARTBEAT)
        owe_telemetry(r);
    return true;
}

static int body_bytes(uint8_t type) {
    switch (type) {
    case DR_HEADING_COMMAND: return 4;
    case DR_STOP:
    case DR_ESTOP:
    case DR_CLEAR_ESTOP:
    case DR_HEARTBEAT: return 0;
    case DR_TELEMETRY: return 9;
    default: return -1;
    }
}

/* Checks the frame in rx in the order the host's decoder does, so both count alike. */
static uint8_t end_frame(dr_robot *r) {
    uint8_t *p = r->rx;
    int n = cobs_decode(p, r->rx_len);
    if (n < HEADER_BYTES + CRC_BYTES) {
        r->stats.bad_length++;
        return 0;
    }
    if (get_u16(p + n - CRC_BYTES) != crc16(p, (uint8_t)(n - CRC_BYTES))) {
        r->stats.crc_errors++;
        return 0;
    }
    if (p[0] != DR_PROTOCOL_VERSION) {
        r->stats.bad_version++;
        return 0;
    }
    uint8_t type = p[1];
    int body = body_bytes(type);
    if (body < 0) {
        r->stats.unknown_type++;
        return 0;
    }
    if (n != HEADER_BYTES + body + CRC_BYTES) {
        r->stats.bad_length++;
        return 0;
    }
    if (type == DR_TELEMETRY && p[HEADER_BYTES + 6] > DR_WATCHDOG) {
        r->stats.bad_value++;
        return 0;
    }
    r->stats.frames_ok++;
    return accept(r, type, p[2], get_u16(p + 3), p + HEADER_BYTES) ? type : 0;
}

uint8_t dr_feed(dr_robot *r, uint8_t byte) {
    if (byte == 0) {  /* a frame boundary; two in a row are idle line */
        uint8_t accepted = r->rx_len > 0 ? end_frame(r) : 0;
        r->rx_len = 0;
        r->rx_overflowed = false;
        return accepted;
    }
    if (r->rx_overflowed)
        return 0;
    if (r->rx_len == DR_MAX_FRAME_BYTES) {
        r->stats.oversize++;
        r->rx_len = 0;
        r->rx_overflowed = true;
        return 0;
    }
    r->rx[r->rx_len++] = byte;
    return 0;
}

/* --- control ------------------------------------------------------------------------------ */

/* Heading PID -> turn rate, then the wheel speed cap: turning has priority over speed. */
static void control(dr_robot *r, float dt_s, float heading_rad, float turn_rate_radps) {
    const dr_params *p = &r->params;
    float error = wrap_angle(r->target_heading_rad - heading_rad);
    float max_turn = min_f(p->max_turn_rate_radps, 2.0f * p->max_wheel_speed_mps / p->wheel_base_m);
    float limit = p->integral_limit_rad_s;
    float integral = clamp_f(r->integral_rad_s + error * dt_s, -limit, limit);
    /* The derivative acts on the measured turn rate, so a new heading gives no kick. */
    float command = p->kp * error + p->ki * integral - p->kd * turn_rate_radps;
    if (fabsf(command) <= max_turn || command * error < 0.0f)
        r->integral_rad_s = integral;  /* integrate only while unsaturated (anti-wind-up) */
    float turn = clamp_f(command, -max_turn, max_turn);
    float wheel_offset = 0.5f * fabsf(turn) * p->wheel_base_m;
    drive(r, min_f(r->target_speed_mps, p->max_wheel_speed_mps - wheel_offset), turn);
}

void dr_tick(dr_robot *r, float dt_s, float heading_rad, float turn_rate_radps) {
    if (r->state == DR_MOVING && r->since_command_s >= DR_WATCHDOG_S)
        halt(r, DR_WATCHDOG);
    if (r->state == DR_MOVING)
        control(r, dt_s, heading_rad, turn_rate_radps);
    /* The ages only matter up to the watchdog period; saturating there keeps them from
     * growing until a step no longer changes them. */
    r->since_accept_s = min_f(r->since_accept_s + dt_s, DR_WATCHDOG_S);
    r->since_command_s = min_f(r->since_command_s + dt_s, DR_WATCHDOG_S);
    r->until_telemetry_s -= dt_s;
    if (r->until_telemetry_s <= 0.0f) {
        owe_telemetry(r);
        /* A starved caller gets one frame late, not a burst of catch-up frames. */
        r->until_telemetry_s = max_f(r->until_telemetry_s + DR_TELEMETRY_PERIOD_S, 0.0f);
    }
}

/* --- telemetry ---------------------------------------------------------------------------- */

uint8_t dr_take_telemetry(dr_robot *r, uint8_t out[DR_TELEMETRY_FRAME_BYTES]) {
    if (r->telemetry_owed == 0)
        return 0;
    r->telemetry_owed--;
    r->telemetry_seq++;
    uint8_t p[TELEMETRY_PAYLOAD_BYTES];
    p[0] = DR_PROTOCOL_VERSION;
    p[1] = DR_TELEMETRY;
    p[2] = r->id;
    put_u16(p + 3, r->telemetry_seq);
    put_u16(p + 5, angle_to_units(r->target_heading_rad));
    put_u16(p + 7, fixed_to_units(r->speed_mps, SPEED_UNITS_PER_MPS, -32768, 32767));
    put_u16(p + 9, fixed_to_units(r->battery_v, VOLTAGE_UNITS_PER_V, 0, 65535));
    p[11] = (uint8_t)r->state;
    put_u16(p + 12, r->last_seq);
    put_u16(p + 14, crc16(p, TELEMETRY_PAYLOAD_BYTES - CRC_BYTES));
    out[0] = 0;
    uint8_t len = cobs_encode(p, TELEMETRY_PAYLOAD_BYTES, out + 1);
    out[1 + len] = 0;
    return (uint8_t)(len + 2);
}
